// eyetohand page, step 5: verify the shown calibration on fresh pairs (POST .../verify); the record
// joins its cell's verification history, announced as the event "eyetohand:verified".

import { $, el, setStatus } from "./dom.js";
import { api, calibrationPath } from "./http.js";
import { fmt, fmtLen, lengthText } from "./format.js";
import { state } from "./state.js";

const verifyState = { cid: null, pairs: null };   // pairs: {source, units, pairs} from /api/pairs/parse

function showVerifyCard(view) {
  $("#verify-card").hidden = false;
  $("#verify-units").textContent = `(${view.units})`;
  if (verifyState.cid !== view.id) {       // another calibration: its own verification
    verifyState.cid = view.id;
    $("#verify-out").hidden = true;
    setStatus($("#verify-status"), verifyState.pairs ? `${verifyState.pairs.pairs.length} fresh pairs from ${verifyState.pairs.source}` : "");
  }
}

async function verifyParse(text, name) {
  try {
    const body = { text, name };
    if (!/\.json$/i.test(name) && state.result) body.units = state.result.units;   // the calibration's unit
    verifyState.pairs = await api("POST", "/api/pairs/parse", body);
    setStatus($("#verify-status"), `${verifyState.pairs.pairs.length} fresh pairs from ${verifyState.pairs.source}`, "ok");
    return true;
  } catch (e) { verifyState.pairs = null; setStatus($("#verify-status"), e.message, "error"); return false; }
}

async function verifyUpload(ev) {
  const f = ev.target.files[0];
  if (!f) return;
  $("#verify-text").value = "";
  await verifyParse(await f.text(), f.name);
  ev.target.value = "";
}

async function runVerify() {
  if (!state.result) return;
  const pasted = $("#verify-text").value.trim();
  if (pasted && !(await verifyParse(pasted, "pasted.csv"))) return;
  if (!verifyState.pairs) { setStatus($("#verify-status"), "upload or paste the fresh pairs first", "error"); return; }
  const body = { pairs: verifyState.pairs.pairs };
  const tol = $("#verify-tol").value.trim();
  if (tol !== "") body.tolerance = parseFloat(tol);
  $("#verify-run").disabled = true;
  setStatus($("#verify-status"), "verifying…");
  try {
    const v = await api("POST", calibrationPath(state.result.id, "/verify"), body);
    drawVerification(v);
    document.dispatchEvent(new CustomEvent("eyetohand:verified", { detail: { calibration: state.result.id } }));
    setStatus($("#verify-status"), `${v.n} fresh pairs from ${verifyState.pairs.source}`);
  } catch (e) { setStatus($("#verify-status"), e.message, "error"); $("#verify-out").hidden = true; }
  $("#verify-run").disabled = false;
}

function drawVerification(v) {
  const u = v.units, pt = v.pattern || {};
  // the calibration's lengths at its own size; in another unit, at the size of this rms
  const L = (x) => (state.result && state.result.units === u ? fmtLen(x, state.result) : lengthText(x, u, v.rms));
  $("#verify-out").hidden = false;
  const verdict = $("#verify-verdict");
  verdict.textContent = `${v.verdict.toUpperCase()}: rms ${L(v.rms)} ${u} ${v.passed ? "≤" : ">"} tolerance ${L(v.tolerance)} ${u}`;
  verdict.className = `verdict ${v.passed ? "pass" : "fail"}`;
  const rows = [
    ["rms error", [`${L(v.rms)} ${u}`, "rms"]],
    ["max error", [`${L(v.max)} ${u} (pair ${v.worst_id})`, "max"]],
    ["expected rms", [v.expected_rms != null ? `${L(v.expected_rms)} ${u} = √(2σ² + predicted²), noise σ ${L(v.noise_sigma)} ${u} per coordinate` : "not available (no noise estimate)", "expected"]],
    ["tolerance", [`${L(v.tolerance)} ${u} on the rms (${v.tolerance_rule})`, "tolerance"]],
    ["diagnosis", [pt.text || "", "diagnosis"]],
  ];
  for (const w of v.warnings || []) rows.push(["warning", [w, "warning"]]);
  $("#verify-summary tbody").replaceChildren(...rows.map(([k, [text, id]]) => {
    const td = el("td", { text });
    if (id === "warning") td.className = "flag"; else td.id = `verify-${id}`;
    return el("tr", {}, el("td", { text: k }), td);
  }));
  const suspects = new Set(pt.suspects || []);
  $("#verify-table tbody").replaceChildren(...v.points.map((p) => {
    const tr = el("tr", { "data-id": p.id });
    if (suspects.has(p.id)) tr.className = "suspect";
    const flag = (suspects.has(p.id) ? "far off " : "") + (p.inside ? "" : "outside");
    for (const x of [p.id, fmt(p.u, 2), fmt(p.v, 2), L(p.dx), L(p.dy), L(p.dz), L(p.error), L(p.expected), flag.trim()])
      tr.append(el("td", { text: x }));
    return tr;
  }));
  $("#verify-table thead tr").replaceChildren(...["id", "u (px)", "v (px)", `dx (${u})`, `dy (${u})`, `dz (${u})`,
    `|e| (${u})`, `expected (${u})`, "flag"].map((h) => el("th", { text: h })));
}

export function wireVerify() {
  document.addEventListener("eyetohand:shown", (ev) => showVerifyCard(ev.detail));
  $("#verify-file").addEventListener("change", verifyUpload);
  $("#verify-toggle-paste").addEventListener("click", () => { $("#verify-paste-box").hidden = !$("#verify-paste-box").hidden; });
  $("#verify-run").addEventListener("click", runVerify);
}
