// eyetohand page: the paper-style comparison of methods (GET /api/paper/compare): the 2-norm error
// of each check point for each method, as a bar chart like the paper's Fig. 5 and as tables.

import { $, el, setStatus, tableFrom } from "./dom.js";
import { api } from "./http.js";
import { fmt, lengthText } from "./format.js";
import { axes, niceTicks, svg, text, tickLabel } from "./plot.js";

// Find the per-check-point errors of each method in the comparison: {method: [e1, e2, ...]}.
function findErrorTable(obj) {
  if (!obj || typeof obj !== "object") return null;
  const isNums = (a) => Array.isArray(a) && a.length > 0 && a.every((x) => typeof x === "number" || x === null);
  const entries = Object.entries(obj).filter(([, v]) => isNums(v));
  if (entries.length >= 2 && entries.every(([, v]) => v.length === entries[0][1].length)) return Object.fromEntries(entries);
  // {method: {errors: [...]}} or a list of {name, errors}
  for (const key of ["errors", "norm", "norms", "error", "check_errors", "e"]) {
    const m = {};
    const items = Array.isArray(obj) ? obj.map((r) => [r.method || r.name || r.label, r]) : Object.entries(obj);
    for (const [name, v] of items) if (v && typeof v === "object" && isNums(v[key])) m[name] = v[key];
    if (Object.keys(m).length >= 2) return m;
  }
  for (const v of Object.values(obj)) {
    if (v && typeof v === "object") { const t = findErrorTable(v); if (t) return t; }
  }
  return null;
}

async function runCompare() {
  setStatus($("#compare-status"), "running the paper's methods on the check points…");
  $("#compare-run").disabled = true;
  try {
    const res = await api("GET", `/api/paper/compare?seed=${parseInt($("#seed").value || "0", 10)}&preset=${encodeURIComponent($("#preset").value || "paper")}`);
    drawCompare(res);
    setStatus($("#compare-status"), "");
  } catch (e) { setStatus($("#compare-status"), e.message, "error"); }
  $("#compare-run").disabled = false;
}

function compareTable(res) {
  // eyetohand.analysis.paper: {check: {ids}, methods: [{key, label, source, norm: [...], summary}], units}
  if (Array.isArray(res.methods) && res.methods.length && res.methods.every((m) => Array.isArray(m.norm))) {
    return { ids: (res.check && res.check.ids) || res.methods[0].norm.map((_, i) => String(i + 1)),
             methods: res.methods.map((m) => ({ key: m.key, label: m.label || m.key, source: m.source, norm: m.norm, summary: m.summary })) };
  }
  const t = findErrorTable(res);   // any other shape: {method: [errors]} somewhere in it
  if (!t) return null;
  const names = Object.keys(t);
  return { ids: res.check_ids || t[names[0]].map((_, i) => String(i + 1)),
           methods: names.map((k) => ({ key: k, label: k, source: "", norm: t[k], summary: null })) };
}

const COLORS = ["#1f6feb", "#2e7d32", "#f0a030", "#8e24aa", "#9aa5b1", "#c62828", "#00838f"];

// The grouped bar chart of the 2-norm error per check point, Fig. 5 style.
function compareChart(ids, methods, u) {
  const n = ids.length;
  const W = 760, T = 14, R = 10, L = 56, B = 40 + 18 * methods.length, H = 230 + B;   // one legend line per method
  const s = svg("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": "2-norm error per check point and method", id: "compare-svg" });
  const all = methods.flatMap((m) => m.norm.filter((x) => x != null));
  const ymax = Math.max(...all, 1e-12) * 1.1;
  axes(s, W, H, L, R, T, B);
  const Y = (v) => T + (H - T - B) * (1 - v / ymax);
  const yts = niceTicks(0, ymax);
  for (const tk of yts) {
    s.append(svg("line", { x1: L, x2: W - R, y1: Y(tk), y2: Y(tk), stroke: "#e6e9ee" }));
    s.append(text(L - 6, Y(tk) + 4, tickLabel(tk, yts.step), "end"));
  }
  const gw = (W - L - R) / n, bw = gw * 0.84 / methods.length;
  const opacity = (m) => (m.source === "printed" ? 0.45 : 1);
  for (let i = 0; i < n; i++) {
    methods.forEach((m, j) => {
      const v = m.norm[i];
      if (v == null) return;
      const r = svg("rect", { x: L + gw * i + gw * 0.08 + bw * j, y: Y(v), width: Math.max(bw - 1, 1), height: Y(0) - Y(v),
                              fill: COLORS[j % COLORS.length], "fill-opacity": opacity(m) });
      const tt = svg("title"); tt.textContent = `${m.label}, point ${ids[i]}: ${fmt(v)} ${u}`; r.append(tt);
      s.append(r);
    });
    s.append(text(L + gw * (i + 0.5), H - B + 14, ids[i], "middle"));
  }
  methods.forEach((m, j) => {
    const x = L, y = H - B + 34 + 18 * j;
    s.append(svg("rect", { x, y: y - 10, width: 12, height: 12, fill: COLORS[j % COLORS.length], "fill-opacity": opacity(m) }));
    s.append(text(x + 16, y, m.label, "start", undefined, 13));
  });
  s.append(text(14, T + (H - T - B) / 2, `2-norm error (${u})`, "middle", `rotate(-90 14 ${T + (H - T - B) / 2})`));
  return s;
}

function drawCompare(res) {
  const out = $("#compare-out");
  const cmp = compareTable(res);
  if (!cmp) { out.replaceChildren(el("pre", { text: JSON.stringify(res, null, 2) })); return; }
  const u = res.units || "mm", ids = cmp.ids.map(String), methods = cmp.methods;
  const rms = (a) => Math.sqrt(a.reduce((s, x) => s + x * x, 0) / a.length);
  // summary: one row per method
  const sumRows = methods.map((m) => ({ method: m.label, source: m.source,
    rms: m.summary ? m.summary.rms : rms(m.norm), mean: m.summary ? m.summary.mean : m.norm.reduce((a, b) => a + b, 0) / m.norm.length,
    max: m.summary ? m.summary.max : Math.max(...m.norm) }));
  const scale = Math.min(...sumRows.map((r) => r.rms).filter((x) => x > 0));
  const fl = (x) => lengthText(x, u, scale);
  const summary = tableFrom(sumRows, [{ key: "method" }, { key: "source" }, { key: "rms", label: `rms (${u})`, format: fl },
                                      { key: "mean", label: `mean (${u})`, format: fl }, { key: "max", label: `max (${u})`, format: fl }]);
  summary.id = "compare-summary";
  // per check point
  const rows = ids.map((id, i) => Object.fromEntries([["point", id], ...methods.map((m, j) => [`m${j}`, m.norm[i]])]));
  const t = tableFrom(rows, [{ key: "point", label: "check point" }, ...methods.map((m, j) => ({ key: `m${j}`, label: m.label, format: fl }))]);
  t.id = "compare-table";
  out.replaceChildren(el("div", { class: "plot" }, compareChart(ids, methods, u)), el("h3", { text: "Summary over the check points" }),
    el("div", { class: "scroll" }, summary), el("h3", { text: `2-norm error per check point (${u})` }), el("div", { class: "scroll" }, t),
    el("p", { class: "muted small", text: "Computed: fitted here on Table 1. Printed (pale bars): the paper's own predictions, compared with the same actual coordinates." }));
}

export function wirePaper() {
  $("#compare-run").addEventListener("click", runCompare);
}
