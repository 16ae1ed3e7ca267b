// eyetohand page, step 3: a stored calibration's result view (GET /api/calibrations/{id}/result):
// the error summary, the model-selection table, the rejected pairs, the per-pair residuals and the
// plots.  Every number is the service's; this module only formats and draws.  Showing a
// calibration is announced as the event "eyetohand:shown" (detail: the view) to the other steps.

import { $, el, saveBlob, setStatus, tableFrom } from "./dom.js";
import { api, calibrationPath } from "./http.js";
import { fmt, fmtLen, lengthText } from "./format.js";
import { drawFitness, optimizerSummary } from "./fitness.js";
import { drawResiduals } from "./residuals.js";
import { setAddress, state } from "./state.js";

function residualKindText(view) {
  return view.residual_kind === "leave-one-out"
    ? "Each pair as the fit to the other pairs maps it (closed-form leave-one-out): a residual-corrected model " +
      "nearly interpolates its own pairs, so its training residuals say nothing about new points."
    : "The fit's own residuals on its pairs (training residuals: smaller than the error on new points).";
}

// The tool offset or the tool angle line, when the calibration has one.
function toolRow(view, L) {
  const to = view.tool_offset, u = view.units;
  if (to && Array.isArray(to.offset)) {
    const sd = Array.isArray(to.cov) ? [Math.sqrt(Math.max(to.cov[0][0], 0)), Math.sqrt(Math.max(to.cov[1][1], 0))] : [NaN, NaN];
    return ["tool offset", [`dx ${L(to.offset[0])} ± ${L(sd[0])}, dy ${L(to.offset[1])} ± ${L(sd[1])} ${u}, ` +
      `radius ${L(to.radius)} ${u} (${to.angles.length} tool angles; map without rz commands rz = ${fmt(to.rz_ref)})`, "tool-offset"]];
  }
  // the library's own line (the declared on-axis target, or the pairs' one angle)
  if (view.tool_angle) return ["tool angle", [view.tool_angle.replace(/^tool angle: /, ""), "tool-angle"]];
  return null;
}

// The error summary's rows: [label, text] or [label, [text, id]] (the cell's id `sum-<id>`).
function summaryRows(view) {
  const m = view.metrics, u = view.units, o = view.optimizer || {}, d = view.diagnostics || {};
  const e = view.expected_error || {};
  const L = (x) => fmtLen(x, view);
  // the training residuals at their own size: a smoother's are far below its error on new points
  const T = (x) => lengthText(x, u, m.rms);
  const how = [e.how, e.se != null ? `se ${L(e.se)} ${u}` : "", e.max != null ? `largest held-out ${L(e.max)} ${u}` : "",
               e.note || ""].filter((x) => x).join("; ");
  const rows = [
    ["model", [`${view.model} (${view.size})`, "model"]],
    ["optimizer", `${o.name || "none"}${o.settings && o.settings.preset ? ` (preset ${o.settings.preset})` : ""}, seed ${o.seed}`],
    ["pairs", String(m.n)],
    ["expected error on new points", [e.rms != null ? `${L(e.rms)} ${u} rms` : "no held-out estimate", "expected"]],
    ["obtained by", [how, "how"]],
    ["training residuals", [`rms ${T(m.rms)} ${u}, mean ${T(m.mean)} ${u}, max ${T(m.max)} ${u} on the pairs fitted`, "training"]],
    ["what it did", [optimizerSummary(o, view.history), "optimizer"]],
  ];
  const unc = d.uncertainty || {};
  if (typeof d.noise_sigma === "number") rows.push(["noise sigma", `${L(d.noise_sigma)} ${u}${d.dof != null ? ` (${d.dof} dof)` : ""}`]);
  if (typeof unc.predicted_error_rms_at_pairs === "number")
    rows.push(["predicted 1σ error", `${L(unc.predicted_error_rms_at_pairs)} ${u} rms at the pairs, max ${L(unc.predicted_error_max_at_pairs)} ${u}`]);
  if (typeof d.condition_number === "number") rows.push(["condition number", fmt(d.condition_number, 3)]);
  const tool = toolRow(view, L);
  if (tool) rows.push(tool);
  const rejected = (d.outliers && d.outliers.rejected) || [];
  rows.push(["outliers", rejected.length ? `${rejected.length} rejected` : (d.outliers ? "none rejected" : "not checked")]);
  const skip = ["selection", "outliers", "condition_number", "cv", "noise_sigma", "dof", "uncertainty", "hull", "warnings"];
  for (const [k, v] of Object.entries(d)) {
    if (skip.includes(k)) continue;
    if (typeof v === "number" || typeof v === "string") rows.push([k.replace(/_/g, " "), typeof v === "number" ? fmt(v) : v]);
  }
  for (const w of Array.isArray(d.warnings) ? d.warnings : []) rows.push(["warning", [typeof w === "string" ? w : JSON.stringify(w), "warning"]]);
  return rows;
}

function drawSummary(view) {
  $("#summary tbody").replaceChildren(...summaryRows(view).map(([k, v]) => {
    const td = el("td");
    if (Array.isArray(v)) {
      if (v[1] !== "warning") td.id = `sum-${v[1]}`;
      td.textContent = v[0];
      if (v[1] === "expected") td.className = "big";
      if (v[1] === "warning") td.className = "flag";
    }
    else td.textContent = v;
    return el("tr", {}, el("td", { text: k }), td);
  }));
}

// The model-selection table of `auto`.
function drawSelection(view) {
  const sel = (view.diagnostics || {}).selection, u = view.units;
  $("#selection-box").hidden = !(sel && Array.isArray(sel.candidates));
  if (!(sel && Array.isArray(sel.candidates))) return;
  const L = (x) => fmtLen(x, view);
  // training rms at the decimals of the smallest one (a smoother's is far below the others')
  const trains = sel.candidates.map((c) => c.train_rms).filter((x) => typeof x === "number" && x > 0);
  const trainL = (x) => lengthText(x, u, trains.length ? Math.min(...trains) : view.metrics.rms);
  const t = tableFrom(sel.candidates, [
    // a smoother's size is its effective number of parameters (dof), as in the CLI's table
    { key: "model" }, { key: "n_params", label: "params", format: (v, r) => (r.dof != null ? r.dof.toFixed(1) : String(v)) },
    { key: "cv_rms", label: `CV rms (${u})`, format: L }, { key: "cv_se", label: `± se (${u})`, format: L },
    { key: "train_rms", label: `train rms (${u})`, format: trainL }, { key: "max", label: `max (${u})`, format: L },
    { key: "note", label: "note", format: (v) => v || "" }],
    { rowClass: (r) => (r.model === sel.chosen ? "current" : "") });
  $("#selection").replaceChildren(el("p", { class: "muted small", text: sel.reason || "" }), el("div", { class: "scroll" }, t));
}

// The rejected pairs, and the per-pair table: training residuals, or a smoother's leave-one-out
// ones (the service says which).
function drawResidualTable(view) {
  const u = view.units, L = (x) => fmtLen(x, view), d = view.diagnostics || {};
  const rejected = (d.outliers && d.outliers.rejected) || [];
  $("#outlier-box").hidden = rejected.length === 0;
  $("#outlier-list").replaceChildren(...rejected.map((r) =>
    el("div", { class: "flag", text: `${r.id}${r.residual != null ? `: residual ${L(r.residual)} ${u}` : ""}` })));
  $("#residuals-title").textContent = view.residual_kind === "leave-one-out" ? "Per-pair leave-one-out residuals" : "Per-pair training residuals";
  $("#residuals-kind").textContent = residualKindText(view);
  const worst = Math.max(...view.residuals.map((r) => r.norm));
  $("#results-table tbody").replaceChildren(...view.residuals.map((r) => {
    const tr = el("tr", { "data-id": r.id });
    if (r.outlier) tr.className = "outlier"; else if (r.norm === worst) tr.className = "worst";
    for (const v of [r.id, fmt(r.u, 2), fmt(r.v, 2), L(r.dx), L(r.dy), L(r.dz), L(r.norm)]) tr.append(el("td", { text: v }));
    tr.append(el("td", { text: r.outlier ? "yes" : "" }));
    return tr;
  }));
  $("#results-table thead tr").replaceChildren(...["id", "u (px)", "v (px)", `dx (${u})`, `dy (${u})`, `dz (${u})`,
    `|e| (${u})`, "outlier"].map((h) => el("th", { text: h })));
}

export async function showCalibration(id) {
  const view = await api("GET", calibrationPath(id, "/result"));
  state.result = view;
  setAddress("calibration", view.id);
  $("#results-card").hidden = false;
  $("#map-card").hidden = false;
  $("#result-id").textContent = view.id;
  document.dispatchEvent(new CustomEvent("eyetohand:shown", { detail: view }));
  drawSummary(view);
  drawSelection(view);
  drawResidualTable(view);
  drawResiduals(view);
  // the chart is per generation: only the PSO has generations (lsq's history is per evaluation)
  const o = view.optimizer || {}, h = (o.name === "pso" && view.history) || [];
  $("#fitness-box").hidden = h.length === 0;
  if (h.length) drawFitness(h, h.length);
  return view;
}

async function download() {
  if (!state.result) return;
  const id = state.result.id;
  const r = await fetch(calibrationPath(id));
  if (!r.ok) { setStatus($("#run-status"), `download failed: ${r.status}`, "error"); return; }
  saveBlob(new Blob([await r.text()], { type: "application/json" }), `eyetohand-${id}.json`);
}

export function wireResult() {
  $("#download").addEventListener("click", download);
}
