// eyetohand operator page, the cells panel: the registry's cells, their calibration versions
// (activate, upload a calibration file, compare two versions' maps), each cell's verification
// history as a plot, and its audit log.  A plain script loaded after app.js; it uses app.js's
// helpers ($, el, svg, api, setStatus, fmt, fmtLen, niceTicks, tickLabel, text, axes,
// showCalibration).  Every number shown is the service's.
"use strict";

const cells = {
  list: [],             // GET /api/cells
  name: null,           // the cell shown
  detail: null,         // GET /api/cells/{name}
};

// eyetohand.core.units.UNIT_TO_MM (tests/test_browser.py checks the copy against it): a cell's
// verifications in several units are drawn in one
const UNIT_TO_MM = { mm: 1.0, m: 1000.0, cm: 10.0, um: 1e-3, in: 25.4 };
const CELL_KEY = "eyetohand.page.cell";     // the Cell menu of step 2, kept across a reload

const when = (iso) => (iso || "").replace("T", " ").replace(/(\.\d+)?\+00:00$/, " UTC");
const cellPath = (name, rest = "") => `/api/cells/${encodeURIComponent(name)}${rest}`;
// lengths of a version or a comparison: the page's decimals for that size in that unit
const lenOf = (x, units, scale) => fmtLen(x, { units, metrics: { rms: scale } });

function setCellAddress(name) {
  const url = new URL(window.location.href);
  if (name) url.searchParams.set("cell", name); else url.searchParams.delete("cell");
  history.replaceState(null, "", url.pathname + url.search + url.hash);
}

// ------------------------------------------------------------------ the list of cells

async function refreshCells(focusCell) {
  try {
    cells.list = await api("GET", "/api/cells");
  } catch (e) { setStatus($("#cells-status"), e.message, "error"); return; }
  const tb = $("#cells-table tbody");
  tb.replaceChildren(...cells.list.map((c) => {
    const open = el("button", { type: "button", class: "secondary small", text: "open", "aria-label": `open cell ${c.name}` });
    open.addEventListener("click", () => selectCell(c.name));
    const actions = el("td", {}, open);
    if (c.versions === 0) {             // the service deletes empty cells only
      const del = el("button", { type: "button", class: "secondary small delete-cell", text: "delete", "aria-label": `delete cell ${c.name}` });
      del.addEventListener("click", () => deleteCell(c.name));
      actions.append(" ", del);
    }
    return el("tr", { "data-name": c.name }, el("td", { class: "mono", text: c.name }),
      el("td", { class: "mono", text: c.active_id || "none" }), el("td", { text: String(c.versions) }),
      el("td", { class: "desc", text: c.description || "" }), actions);
  }));
  setStatus($("#cells-status"), cells.list.length ? "" : "no cells yet: create one below");
  fillCellMenu();
  const q = new URLSearchParams(window.location.search).get("cell");
  const want = focusCell || cells.name || q;
  if (want && cells.list.some((c) => c.name === want)) await selectCell(want);
  else if (cells.name) { cells.name = null; $("#cell-detail").hidden = true; setCellAddress(null); }
  markCells();
}

function markCells() {
  for (const tr of document.querySelectorAll("#cells-table tbody tr"))
    tr.classList.toggle("current", tr.dataset.name === cells.name);
}

// step 2's Cell menu: none, or a cell whose new version the result becomes
function fillCellMenu() {
  const sel = $("#cell");
  const keep = sel.value || localStorage.getItem(CELL_KEY) || "";
  sel.replaceChildren(el("option", { value: "", text: "none" }),
    ...cells.list.map((c) => el("option", { value: c.name, text: c.name })));
  sel.value = cells.list.some((c) => c.name === keep) ? keep : "";
}

async function createCell(ev) {
  ev.preventDefault();
  const name = $("#cell-name").value.trim();
  const status = $("#cell-create-status");
  try {
    await api("POST", "/api/cells", { name, description: $("#cell-description").value.trim() });
    setStatus(status, `cell ${name} created`, "ok");
    $("#cell-name").value = ""; $("#cell-description").value = "";
    await refreshCells(name);
  } catch (e) { setStatus(status, e.message, "error"); }
}

async function deleteCell(name) {
  if (!confirm(`Delete the empty cell ${name}?`)) return;
  try {
    await api("DELETE", cellPath(name));
    setStatus($("#cells-status"), `cell ${name} deleted`);
  } catch (e) { setStatus($("#cells-status"), e.message, "error"); }
  await refreshCells();
}

// ------------------------------------------------------------------ one cell

async function selectCell(name) {
  let d;
  try { d = await api("GET", cellPath(name)); }
  catch (e) { setStatus($("#cells-status"), `cell ${name}: ${e.message}`, "error"); return; }
  const other = cells.name !== name;
  cells.name = name; cells.detail = d;
  setCellAddress(name);
  $("#cell-detail").hidden = false;
  $("#cell-title").textContent = name;
  $("#cell-about").textContent = `${d.description ? d.description + ". " : ""}Created ${when(d.created)}; ` +
    `${d.versions.length} version${d.versions.length === 1 ? "" : "s"}, active: ${d.active_id || "none"}.`;
  $("#cell-no-active").textContent = d.no_active || "";
  $("#cell-no-active").hidden = !d.no_active;
  drawVersions(d);
  fillCompare(d, other);
  if (other) { $("#cmp-out").hidden = true; setStatus($("#cmp-status"), ""); setStatus($("#cell-status"), ""); }
  markCells();
  await Promise.all([drawHistory(name), drawAudit(name)]);
}

const VERSION_COLUMNS = ["v", "id", "created (UTC)", "created by", "model (optimizer)", "units", "n",
                         "expected error on new points", "training rms", "active", ""];

function drawVersions(d) {
  $("#versions-table thead tr").replaceChildren(...VERSION_COLUMNS.map((h) => el("th", { text: h })));
  $("#versions-table tbody").replaceChildren(...d.versions.map((v) => {
    const tr = el("tr", { "data-id": v.id, class: v.active ? "current" : "" });
    const T = (x) => (x == null ? "–" : lenOf(x, v.units, v.rms));
    const by = `${v.created_by}${v.source && v.source !== "fit" ? ` (${v.source})` : ""}`;
    const expected = v.expected_rms != null ? expectedText(v, false) : "no held-out estimate";
    for (const x of [v.version ?? "", v.id, when(v.created), by, `${v.model || "?"}${v.optimizer ? ` (${v.optimizer})` : ""}`,
                     v.units || "", v.n ?? "", expected, T(v.rms)]) tr.append(el("td", { text: String(x) }));
    tr.cells[1].className = "mono";
    const act = el("td", { class: "active-cell" });
    if (v.active) act.append(el("span", { class: "active-mark", text: "● active" }));
    else {
      const b = el("button", { type: "button", class: "small activate", text: "Activate", "aria-label": `activate ${v.id}` });
      b.addEventListener("click", () => activate(v.id));
      act.append(b);
    }
    const open = el("button", { type: "button", class: "secondary small", text: "open", "aria-label": `open ${v.id}` });
    open.addEventListener("click", () => {
      state.job = null;
      showCalibration(v.id).then(() => $("#results-card").scrollIntoView()).catch((e) => setStatus($("#cell-status"), e.message, "error"));
    });
    tr.append(act, el("td", {}, open));
    return tr;
  }));
}

// the dialog of actions.js shows what changes for the robot first
async function activate(cid) {
  if (await confirmActivate(cells.name, cid, $("#cell-status"))) await refreshCells(cells.name);
}

// a calibration file into the cell, sent as it is: the service validates it as Calibration.load does
async function uploadCalibration(ev) {
  const f = ev.target.files[0];
  ev.target.value = "";
  if (!f || !cells.name) return;
  const status = $("#cell-status");
  setStatus(status, `uploading ${f.name}…`);
  // sent as a new version; "make it the active version" then asks as Activate does (actions.js),
  // except that a cell with no active version takes it at once
  const name = cells.name, activateIt = $("#cell-upload-activate").checked;
  const q = "?" + new URLSearchParams({ filename: f.name.replace(/[\/\\\x00-\x1f]/g, "_").slice(0, 255) });
  try {
    const headers = { "content-type": "application/json" };
    if (actorName()) headers["x-eyetohand-user"] = actorName();
    const r = await fetch(cellPath(cells.name, `/calibrations${q}`), { method: "POST", headers, body: await f.text() });
    const data = await r.json().catch(() => ({}));
    if (!r.ok) throw new Error(typeof data.detail === "string" ? data.detail : `${r.status} ${r.statusText}`);
    setStatus(status, `${f.name} added to ${name} as ${data.id}`, "ok");
    await refreshCells(name);
    refreshStoredList();
    if (activateIt && cells.detail && cells.detail.active_id !== data.id) {
      if (await confirmActivate(name, data.id, status)) await refreshCells(name);
      else setStatus(status, `${f.name} added to ${name} as ${data.id}, not activated`);
    }
  } catch (e) { setStatus(status, `${f.name} was not added: ${e.message}`, "error"); }
}

// the Stored calibrations list of app.js, without telling this panel again
function refreshStoredList() {
  cells.quiet = true;
  try { refreshStored(); } finally { cells.quiet = false; }
}

// ------------------------------------------------------------------ compare two versions

function fillCompare(d, reset) {
  const opts = () => d.versions.map((v) => el("option", { value: v.id,
    text: `v${v.version ?? "?"} ${v.id}${v.active ? " (active)" : ""}` }));
  const [a, b] = [$("#cmp-a"), $("#cmp-b")];
  const keep = reset ? [null, null] : [a.value, b.value];
  a.replaceChildren(...opts()); b.replaceChildren(...opts());
  const ids = d.versions.map((v) => v.id);
  // default: the newest version (B) against the one before it (A)
  a.value = ids.includes(keep[0]) ? keep[0] : (ids[1] || ids[0] || "");
  b.value = ids.includes(keep[1]) ? keep[1] : (ids[0] || "");
  $("#cmp-run").disabled = ids.length === 0;
}

async function compareVersions(ev) {
  ev.preventDefault();
  const a = $("#cmp-a").value, b = $("#cmp-b").value;
  if (!a || !b) return;
  setStatus($("#cmp-status"), "comparing…");
  try {
    const r = await api("GET", cellPath(cells.name, `/compare?a=${encodeURIComponent(a)}&b=${encodeURIComponent(b)}`));
    // the box reaches past the calibrated areas (each version's convex hull): say when the largest
    // difference is where the maps extrapolate (the service compares inside both areas only) (the inside flag of each version's own map)
    const [ia, ib] = await Promise.all([a, b].map((id) => api("POST", `/api/calibrations/${encodeURIComponent(id)}/map`,
      { points: [{ u: r.at_pixel[0], v: r.at_pixel[1] }] }).then((m) => m.points[0].inside, () => null)));
    const where = ia === false && ib === false ? "outside both versions' calibrated areas: the maps extrapolate there"
      : ia === false || ib === false ? `outside the calibrated area of ${ia === false ? "A" : "B"}: it extrapolates there`
      : ia && ib ? "inside both calibrated areas" : "";
    const u = r.units, L = (x) => `${lenOf(x, u, r.max_difference || r.rms_difference)} ${u}`;
    $("#cmp-max").textContent = L(r.max_difference);
    $("#cmp-max").dataset.value = r.max_difference;
    $("#cmp-at").textContent = `(${fmt(r.at_pixel[0], 1)}, ${fmt(r.at_pixel[1], 1)}) px`;
    $("#cmp-at").dataset.value = JSON.stringify(r.at_pixel);
    $("#cmp-rms").textContent = L(r.rms_difference);
    $("#cmp-rms").dataset.value = r.rms_difference;
    const [u0, v0, u1, v1] = r.area;
    $("#cmp-area").textContent = `${r.points} pixels of the area both versions were calibrated on ` +
      `(u ${fmt(u0, 1)} to ${fmt(u1, 1)} px, v ${fmt(v0, 1)} to ${fmt(v1, 1)} px; a ${r.grid} × ${r.grid} grid, ` +
      `the calibration pixels and the area's corners)`;
    $("#cmp-where").textContent = where ? `(${where})` : "";
    $("#cmp-where").classList.toggle("flag", /outside/.test(where));
    $("#cmp-out").hidden = false;
    setStatus($("#cmp-status"), a === b ? "A and B are the same version" : `B ${b} minus A ${a}`);
  } catch (e) { $("#cmp-out").hidden = true; setStatus($("#cmp-status"), e.message, "error"); }
}

// ------------------------------------------------------------------ verification history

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

async function drawHistory(name) {
  let recs;
  try { recs = await api("GET", cellPath(name, "/verifications")); }
  catch (e) { $("#vhist-plot").replaceChildren(); setStatus($("#vhist-legend"), e.message, "error"); return; }
  if (name !== cells.name) return;
  drawHistoryPlot(recs);
  drawHistoryTable(recs);
}

function drawHistoryPlot(recs) {
  if (!recs.length) {
    $("#vhist-plot").replaceChildren();
    $("#vhist-legend").textContent = "No verifications yet: verify a version on fresh pairs (step 5, or POST /api/calibrations/{id}/verify).";
    return;
  }
  // one unit for the plot: the newest record's; older records in another unit are converted
  const unit = recs[recs.length - 1].units || "mm";
  const k = (r) => (UNIT_TO_MM[r.units || unit] || 1) / (UNIT_TO_MM[unit] || 1);
  const rms = recs.map((r) => r.rms * k(r));
  const tol = recs.map((r) => (r.tolerance == null ? null : r.tolerance * k(r)));
  const ts = recs.map((r) => Date.parse(r.time));
  const byTime = ts.every(Number.isFinite);
  const xs = byTime ? ts : recs.map((_, i) => i);
  let x0 = Math.min(...xs), x1 = Math.max(...xs);
  if (x1 - x0 < (byTime ? 1000 : 1)) { const c = (x0 + x1) / 2, h = byTime ? 30000 : 1; x0 = c - h; x1 = c + h; }
  const pad = (x1 - x0) * 0.05; x0 -= pad; x1 += pad;
  const ymax = Math.max(...rms, ...tol.filter((t) => t != null), 1e-12) * 1.12;
  const yt = niceTicks(0, ymax, 4);
  const labels = yt.map((t) => tickLabel(t, yt.step));
  // drawing units close to the box's own pixels, so the text stays readable on a phone
  const W = Math.round(Math.max(360, Math.min(760, $("#vhist-plot").clientWidth || 760))), H = W < 500 ? 260 : 300;
  const R = 16, T = 16, B = 50;
  const L = 40 + 7.5 * Math.max(3, ...labels.map((s) => s.length));
  const X = (x) => L + (W - L - R) * (x - x0) / (x1 - x0), Y = (v) => T + (H - T - B) * (1 - v / ymax);
  const s = svg("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", id: "vhist-svg",
                         "aria-label": `rms error of each verification over time (${unit}), pass or fail` });
  axes(s, W, H, L, R, T, B);
  yt.forEach((t, i) => {
    if (Y(t) < T - 0.5) return;
    s.append(svg("line", { x1: L, x2: W - R, y1: Y(t), y2: Y(t), stroke: "#e6e9ee" }));
    s.append(text(L - 6, Y(t) + 4, labels[i], "end", undefined, 13));
  });
  const nt = W < 500 ? 3 : 5;
  const xt = byTime ? timeTicks(x0, x1, nt) : niceTicks(0, recs.length - 1, Math.min(nt, recs.length)).filter(Number.isInteger);
  for (const t of xt) {
    const x = X(t);
    s.append(svg("line", { x1: x, x2: x, y1: H - B, y2: H - B + 4, stroke: "#5f6b7a" }));
    const lab = byTime ? timeLabel(t, xt.step) : String(t + 1);
    const half = 3.8 * lab.length, xx = Math.min(Math.max(x, L + half), W - R - half);   // inside the plot
    s.append(text(xx, H - B + 18, lab, "middle", undefined, 13));
  }
  const days = byTime ? [...new Set(ts.map((t) => new Date(t).toISOString().slice(0, 10)))] : [];
  const xlab = byTime ? `verified (UTC${xt.step < 86400000 ? `, ${days[0]}${days.length > 1 ? ` to ${days[days.length - 1]}` : ""}` : ""})`
                      : "verification (oldest to newest)";
  s.append(text(L + (W - L - R) / 2, H - 10, xlab, "middle", undefined, 13));
  const ymid = T + (H - T - B) / 2;
  s.append(text(15, ymid, `rms error (${unit})`, "middle", `rotate(-90 15 ${ymid})`, 13));
  // the rms trend (thin line), then each record: its tolerance (a bar, when it has one) and its rms
  if (recs.length > 1) {
    s.append(svg("polyline", { points: recs.map((_, i) => `${X(xs[i]).toFixed(1)},${Y(rms[i]).toFixed(1)}`).join(" "),
                               fill: "none", stroke: "#9aa5b1", "stroke-width": 1.2, class: "rms-line" }));
  }
  recs.forEach((r, i) => {
    const g = svg("g", { class: `vpt ${r.passed ? "pass" : "fail"}`, "data-id": r.id, "data-rms": r.rms,
                         "data-time": r.time });
    const title = svg("title");
    title.textContent = `verification ${r.id}, ${when(r.time)}: ${r.status}, rms ${lenOf(r.rms, r.units, r.rms)} ${r.units}` +
      (r.tolerance != null ? ` (tolerance ${lenOf(r.tolerance, r.units, r.rms)} ${r.units})` : "") + `, ${r.n} pairs, version ${r.calibration_id}`;
    g.append(title);
    if (tol[i] != null) g.append(svg("line", { x1: X(xs[i]) - 10, x2: X(xs[i]) + 10, y1: Y(tol[i]), y2: Y(tol[i]),
                                                stroke: "#b26a00", "stroke-width": 2.5, class: "tol" }));
    g.append(svg("circle", { cx: X(xs[i]), cy: Y(rms[i]), r: 5.5, fill: r.passed ? "#2e7d32" : "#c62828",
                             stroke: "#fff", "stroke-width": 1.5 }));
    s.append(g);
  });
  $("#vhist-plot").replaceChildren(s);
  const mixed = new Set(recs.map((r) => r.units)).size > 1;
  const nPass = recs.filter((r) => r.passed).length;
  $("#vhist-legend").replaceChildren(
    `${recs.length} verification${recs.length === 1 ? "" : "s"}, oldest first: `,
    el("span", { class: "pass-key", text: "●" }), ` pass (${nPass}), `, el("span", { class: "fail-key", text: "●" }),
    ` fail (${recs.length - nPass}): the rms error on the fresh pairs; `, el("span", { class: "tol-key", text: "—" }),
    ` its tolerance (the rms allowed).${mixed ? ` Records in other units are drawn in ${unit}.` : ""}`);
}

function drawHistoryTable(recs) {
  $("#vhist-table thead tr").replaceChildren(...["#", "verified (UTC)", "version", "n", "rms", "tolerance", "verdict", "diagnosis"]
    .map((h) => el("th", { text: h })));
  $("#vhist-table tbody").replaceChildren(...recs.slice().reverse().map((r) => {
    const L = (x) => (x == null ? "–" : `${lenOf(x, r.units, r.rms)} ${r.units}`);
    const tr = el("tr", { "data-id": r.id, class: r.passed ? "" : "suspect" });
    for (const x of [r.id, when(r.time), r.calibration_id, r.n, L(r.rms), L(r.tolerance), r.status, r.text || r.diagnosis || ""])
      tr.append(el("td", { text: String(x) }));
    tr.cells[2].className = "mono"; tr.cells[7].className = "desc";
    return tr;
  }));
}

// ------------------------------------------------------------------ audit log

async function drawAudit(name) {
  let rows;
  try { rows = await api("GET", `/api/audit?cell=${encodeURIComponent(name)}&limit=50`); }
  catch (e) { $("#audit-table tbody").replaceChildren(); return; }
  if (name !== cells.name) return;
  const detail = (d) => Object.entries(d || {}).filter(([, v]) => v !== "")
    .map(([k, v]) => `${k} ${v === null ? "none" : typeof v === "number" ? fmt(v) : typeof v === "object" ? JSON.stringify(v) : v}`).join(", ");
  $("#audit-table tbody").replaceChildren(...rows.map((a) => el("tr", { "data-id": a.id, "data-action": a.action },
    el("td", { text: when(a.at) }), el("td", { text: a.actor }), el("td", { text: a.action }),
    el("td", { class: "mono", text: a.calibration_id || "" }), el("td", { class: "desc", text: detail(a.detail) }))));
}

// ------------------------------------------------------------------ who makes the changes

// the service takes a printable name of at most 100 characters; a header carries Latin-1 only
function setActor() {
  const name = $("#actor").value.trim();
  if (name && !/^[\x20-\x7e\u00a0-\u00ff]{1,100}$/.test(name)) {
    setStatus($("#actor-status"), "your name: at most 100 printable Latin-1 characters (a header carries no others); " +
      "changes are logged with this computer's address until it is fixed", "error");
    try { localStorage.removeItem(ACTOR_KEY); } catch (e) { /* storage off */ }
    return;
  }
  try { if (name) localStorage.setItem(ACTOR_KEY, name); else localStorage.removeItem(ACTOR_KEY); } catch (e) { /* storage off */ }
  setStatus($("#actor-status"), name ? `changes are logged as ${name}` : "");
}

// ------------------------------------------------------------------ wiring

// app.js tells when the stored calibrations changed (a fit, a delete; at start-up too)
document.addEventListener("eyetohand:stored", (ev) => { if (!cells.quiet) refreshCells(ev.detail && ev.detail.cell); });
// a verification run in step 5 adds to a cell's history
document.addEventListener("eyetohand:verified", () => { if (cells.name) selectCell(cells.name); });

document.addEventListener("DOMContentLoaded", () => {
  $("#actor").value = actorName();
  $("#actor").addEventListener("input", setActor);
  $("#cell-create-form").addEventListener("submit", createCell);
  $("#cell-upload").addEventListener("change", uploadCalibration);
  $("#cmp-form").addEventListener("submit", compareVersions);
  $("#cell").addEventListener("change", () => {
    try { localStorage.setItem(CELL_KEY, $("#cell").value); } catch (e) { /* storage off */ }
  });
});
