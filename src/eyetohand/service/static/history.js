// eyetohand page, the cells panel: a cell's verification history (GET /api/cells/{name}/verifications)
// as an SVG plot of each record's rms error and tolerance over time, pass or fail, and as a table.

import { $, el, setStatus } from "./dom.js";
import { api, cellPath } from "./http.js";
import { lengthText, unitToMm, when } from "./format.js";
import { axes, niceTicks, svg, text, tickLabel } from "./plot.js";

// time axis steps (ms): seconds to years
const TIME_STEPS = [1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 10800, 21600, 43200,
                    86400, 172800, 604800, 2592000, 7776000, 31536000].map((s) => s * 1000);

function timeTicks(lo, hi, n = 5) {
  const span = hi - lo;
  const step = TIME_STEPS.find((s) => span / s <= n) || Math.ceil(span / n / 31536000000) * 31536000000;
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi; t += step) out.push(t);
  out.step = step;
  return out;
}

function timeLabel(t, step) {
  const iso = new Date(t).toISOString();          // UTC
  if (step < 60000) return iso.slice(11, 19);
  if (step < 86400000) return iso.slice(11, 16);
  return iso.slice(0, 10);
}

// The history of cell `name`, unless `shown()` says the panel has moved to another cell meanwhile.
export async function drawHistory(name, shown) {
  let recs;
  try { recs = await api("GET", cellPath(name, "/verifications")); }
  catch (e) { $("#vhist-plot").replaceChildren(); setStatus($("#vhist-legend"), e.message, "error"); return; }
  if (!shown()) return;
  drawHistoryPlot(recs);
  drawHistoryTable(recs);
}

// The records in one unit (the newest record's; older ones in another unit converted), on the
// time axis when every record has a time, else in order; the y axis from 0 past the largest value.
function historyData(recs) {
  const unit = recs[recs.length - 1].units || "mm";
  const k = (r) => unitToMm(r.units || unit) / unitToMm(unit);
  const rms = recs.map((r) => r.rms * k(r));
  const tol = recs.map((r) => (r.tolerance == null ? null : r.tolerance * k(r)));
  const ts = recs.map((r) => Date.parse(r.time));
  const byTime = ts.every(Number.isFinite);
  const xs = byTime ? ts : recs.map((_, i) => i);
  let x0 = Math.min(...xs), x1 = Math.max(...xs);
  if (x1 - x0 < (byTime ? 1000 : 1)) { const c = (x0 + x1) / 2, h = byTime ? 30000 : 1; x0 = c - h; x1 = c + h; }
  const pad = (x1 - x0) * 0.05; x0 -= pad; x1 += pad;
  const ymax = Math.max(...rms, ...tol.filter((t) => t != null), 1e-12) * 1.12;
  return { unit, rms, tol, ts, byTime, xs, x0, x1, ymax };
}

// The axes: rms ticks and grid, time (or order) ticks, and their labels.
function historyAxes(s, recs, g) {
  const { W, H, L, R, T, B, X, Y, yt, labels, data } = g;
  axes(s, W, H, L, R, T, B);
  yt.forEach((t, i) => {
    if (Y(t) < T - 0.5) return;
    s.append(svg("line", { x1: L, x2: W - R, y1: Y(t), y2: Y(t), stroke: "#e6e9ee" }));
    s.append(text(L - 6, Y(t) + 4, labels[i], "end", undefined, 13));
  });
  const nt = W < 500 ? 3 : 5, byTime = data.byTime;
  const xt = byTime ? timeTicks(data.x0, data.x1, nt) : niceTicks(0, recs.length - 1, Math.min(nt, recs.length)).filter(Number.isInteger);
  for (const t of xt) {
    const x = X(t);
    s.append(svg("line", { x1: x, x2: x, y1: H - B, y2: H - B + 4, stroke: "#5f6b7a" }));
    const lab = byTime ? timeLabel(t, xt.step) : String(t + 1);
    const half = 3.8 * lab.length, xx = Math.min(Math.max(x, L + half), W - R - half);   // inside the plot
    s.append(text(xx, H - B + 18, lab, "middle", undefined, 13));
  }
  const days = byTime ? [...new Set(data.ts.map((t) => new Date(t).toISOString().slice(0, 10)))] : [];
  const xlab = byTime ? `verified (UTC${xt.step < 86400000 ? `, ${days[0]}${days.length > 1 ? ` to ${days[days.length - 1]}` : ""}` : ""})`
                      : "verification (oldest to newest)";
  s.append(text(L + (W - L - R) / 2, H - 10, xlab, "middle", undefined, 13));
  const ymid = T + (H - T - B) / 2;
  s.append(text(15, ymid, `rms error (${data.unit})`, "middle", `rotate(-90 15 ${ymid})`, 13));
}

// The rms trend (thin line), then each record: its tolerance (a bar, when it has one) and its rms.
function historyPoints(s, recs, { X, Y, data }) {
  const { xs, rms, tol } = data;
  if (recs.length > 1) {
    s.append(svg("polyline", { points: recs.map((_, i) => `${X(xs[i]).toFixed(1)},${Y(rms[i]).toFixed(1)}`).join(" "),
                               fill: "none", stroke: "#9aa5b1", "stroke-width": 1.2, class: "rms-line" }));
  }
  recs.forEach((r, i) => {
    const g = svg("g", { class: `vpt ${r.passed ? "pass" : "fail"}`, "data-id": r.id, "data-rms": r.rms,
                         "data-time": r.time });
    const title = svg("title");
    title.textContent = `verification ${r.id}, ${when(r.time)}: ${r.status}, rms ${lengthText(r.rms, r.units, r.rms)} ${r.units}` +
      (r.tolerance != null ? ` (tolerance ${lengthText(r.tolerance, r.units, r.rms)} ${r.units})` : "") + `, ${r.n} pairs, version ${r.calibration_id}`;
    g.append(title);
    if (tol[i] != null) g.append(svg("line", { x1: X(xs[i]) - 10, x2: X(xs[i]) + 10, y1: Y(tol[i]), y2: Y(tol[i]),
                                                stroke: "#b26a00", "stroke-width": 2.5, class: "tol" }));
    g.append(svg("circle", { cx: X(xs[i]), cy: Y(rms[i]), r: 5.5, fill: r.passed ? "#2e7d32" : "#c62828",
                             stroke: "#fff", "stroke-width": 1.5 }));
    s.append(g);
  });
}

function drawHistoryPlot(recs) {
  if (!recs.length) {
    $("#vhist-plot").replaceChildren();
    $("#vhist-legend").textContent = "No verifications yet: verify a version on fresh pairs (step 5, or POST /api/calibrations/{id}/verify).";
    return;
  }
  const data = historyData(recs);
  const yt = niceTicks(0, data.ymax, 4);
  const labels = yt.map((t) => tickLabel(t, yt.step));
  // drawing units close to the box's own pixels, so the text stays readable on a phone
  const W = Math.round(Math.max(360, Math.min(760, $("#vhist-plot").clientWidth || 760))), H = W < 500 ? 260 : 300;
  const R = 16, T = 16, B = 50;
  const L = 40 + 7.5 * Math.max(3, ...labels.map((s) => s.length));
  const X = (x) => L + (W - L - R) * (x - data.x0) / (data.x1 - data.x0), Y = (v) => T + (H - T - B) * (1 - v / data.ymax);
  const s = svg("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", id: "vhist-svg",
                         "aria-label": `rms error of each verification over time (${data.unit}), pass or fail` });
  const geometry = { W, H, L, R, T, B, X, Y, yt, labels, data };
  historyAxes(s, recs, geometry);
  historyPoints(s, recs, geometry);
  $("#vhist-plot").replaceChildren(s);
  const mixed = new Set(recs.map((r) => r.units)).size > 1;
  const nPass = recs.filter((r) => r.passed).length;
  $("#vhist-legend").replaceChildren(
    `${recs.length} verification${recs.length === 1 ? "" : "s"}, oldest first: `,
    el("span", { class: "pass-key", text: "●" }), ` pass (${nPass}), `, el("span", { class: "fail-key", text: "●" }),
    ` fail (${recs.length - nPass}): the rms error on the fresh pairs; `, el("span", { class: "tol-key", text: "—" }),
    ` its tolerance (the rms allowed).${mixed ? ` Records in other units are drawn in ${data.unit}.` : ""}`);
}

function drawHistoryTable(recs) {
  $("#vhist-table thead tr").replaceChildren(...["#", "verified (UTC)", "version", "n", "rms", "tolerance", "verdict", "diagnosis"]
    .map((h) => el("th", { text: h })));
  $("#vhist-table tbody").replaceChildren(...recs.slice().reverse().map((r) => {
    const L = (x) => (x == null ? "–" : `${lengthText(x, r.units, r.rms)} ${r.units}`);
    const tr = el("tr", { "data-id": r.id, class: r.passed ? "" : "suspect" });
    for (const x of [r.id, when(r.time), r.calibration_id, r.n, L(r.rms), L(r.tolerance), r.status, r.text || r.diagnosis || ""])
      tr.append(el("td", { text: String(x) }));
    tr.cells[2].className = "mono"; tr.cells[7].className = "desc";
    return tr;
  }));
}
