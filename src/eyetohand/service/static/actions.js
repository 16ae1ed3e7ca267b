// eyetohand page: the actions that change what a robot gets (activate a version of a cell, delete a
// calibration).  Each asks the service what it would change first (GET
// /api/cells/{name}/activate-preview, GET /api/calibrations/{id}/delete-preview) and shows it in a
// dialog that names the cell and compares the version with the one in use; the action is sent
// only when the operator confirms, with confirm=geometry or deactivate=true when the service says
// the action needs it.  Every sentence and number shown is the service's.

import { $, el, setStatus } from "./dom.js";
import { api, calibrationPath, cellPath } from "./http.js";
import { fmt, lengthText } from "./format.js";

const vlabel = (v) => (v == null ? "none" : v.version != null ? `v${v.version} (${v.id})` : v.id);

// the comparison of the preview as table rows (label, text, data-value for the numbers)
function previewRows(pv) {
  const rows = [];
  const g = pv.geometry, d = pv.difference, other = pv.target.version != null ? `v${pv.target.version}` : "this version";
  const inUse = pv.active && pv.active.version != null ? `v${pv.active.version}` : "in use";
  if (g) {
    rows.push(["units", `${g.units.in_use} in ${inUse}, ${g.units.other} in ${other}`, null, "units"]);
    const z = (e, u) => (e.multi_height ? `z = ${fmt(e.z[0])} to ${fmt(e.z[1])} ${u}` : `working height z = ${fmt(e.z[0])} ${u}`);
    rows.push(["heights", `${z(g.heights.in_use, g.units.in_use)} in ${inUse}, ${z(g.heights.other, g.units.other)} in ${other}`,
               null, "heights"]);
    const a = g.area;
    const cover = a.covered == null ? "–" : `${Math.round(100 * a.covered)}%`;
    rows.push(["calibrated area", `${other} covers ${cover} of the area ${inUse} was calibrated on ` +
               `(${fmt(a.in_use_px2, 0)} px² in ${inUse}, ${fmt(a.other_px2, 0)} px² in ${other}, ${fmt(a.common_px2, 0)} px² in common)`,
               a.covered, "area"]);
  }
  if (d) {
    const L = (x) => `${lengthText(x, d.units, d.max_difference || d.rms_difference)} ${d.units}`;
    rows.push(["largest difference", `${L(d.max_difference)} at pixel (${fmt(d.at_pixel[0], 1)}, ${fmt(d.at_pixel[1], 1)})` +
               `${d.at_z != null ? ` at z = ${fmt(d.at_z)} ${d.units}` : ""}; rms ${L(d.rms_difference)}, over ${d.points} pixels ` +
               `of the area both were calibrated on`, d.max_difference, "max"]);
  } else if (pv.not_compared) {
    rows.push(["largest difference", `not compared: ${pv.not_compared}`, null, "max"]);
  }
  return rows;
}

// Show the preview in the dialog; resolves true when the operator confirms, false otherwise.
function askDialog(pv, title, okText) {
  const dlg = $("#action-dialog");
  dlg.dataset.action = pv.action;
  dlg.dataset.cell = pv.cell || "";
  dlg.dataset.needs = pv.needs || "";
  $("#action-title").textContent = title;
  $("#action-message").textContent = pv.message[0].toUpperCase() + pv.message.slice(1) + ".";
  $("#action-compare tbody").replaceChildren(...previewRows(pv).map(([k, v, value, key]) => {
    const td = el("td", { text: v, "data-key": key });
    if (value != null) td.dataset.value = value;
    return el("tr", {}, el("td", { text: k }), td);
  }));
  $("#action-compare").hidden = !pv.geometry && !pv.difference && !pv.not_compared;
  const warn = pv.needs === "geometry" ? `The geometry differs: ${pv.differs.join("; ")}.`
    : pv.needs === "deactivate" ? `${pv.refusal}.` : "";
  $("#action-warning").textContent = warn;
  $("#action-warning").hidden = !warn;
  $("#action-ok").textContent = okText;
  $("#action-ok").classList.toggle("danger", !!pv.needs);
  return new Promise((resolve) => {
    dlg.addEventListener("close", () => resolve(dlg.returnValue === "ok"), { once: true });
    dlg.returnValue = "";
    dlg.showModal();
    $("#action-cancel").focus();               // the safe choice has the focus
  });
}

// Activate version `cid` of cell `cell` after the operator has seen what changes.  Returns true when done.
export async function confirmActivate(cell, cid, status) {
  let pv;
  try { pv = await api("GET", `${cellPath(cell, "/activate-preview")}?version=${encodeURIComponent(cid)}`); }
  catch (e) { setStatus(status, e.message, "error"); return false; }
  const ok = pv.needs === "geometry" ? `Activate anyway (another geometry) in ${cell}` : `Activate ${vlabel(pv.target)} in ${cell}`;
  if (!await askDialog(pv, `Activate ${vlabel(pv.target)} in cell ${cell}?`, ok)) {
    setStatus(status, `${vlabel(pv.target)} was not activated; ${cell} keeps ${vlabel(pv.active)}`);
    return false;
  }
  try {
    await api("POST", cellPath(cell, `/activate${pv.needs ? `?confirm=${pv.needs}` : ""}`), { id: pv.target.id });
    setStatus(status, `${pv.target.id} is now the active version of ${cell}`, "ok");
    return true;
  } catch (e) { setStatus(status, e.message, "error"); return false; }
}

// Delete calibration `cid` after the operator has seen which cell's map it changes.  Returns true when done.
export async function confirmDelete(cid, status) {
  let pv;
  try { pv = await api("GET", calibrationPath(cid, "/delete-preview")); }
  catch (e) { setStatus(status, e.message, "error"); return false; }
  const title = pv.cell ? `Delete ${vlabel(pv.target)} of cell ${pv.cell}?` : `Delete calibration ${cid}?`;
  const ok = pv.needs === "deactivate" ? `Delete it and leave ${pv.cell} with no active calibration` : "Delete";
  if (!await askDialog(pv, title, ok)) return false;
  try {
    await api("DELETE", calibrationPath(cid, pv.needs === "deactivate" ? "?deactivate=true" : ""));
    setStatus(status, `${cid} deleted${pv.cell ? ` from ${pv.cell}` : ""}`, "ok");
    return true;
  } catch (e) { setStatus(status, e.message, "error"); return false; }
}
