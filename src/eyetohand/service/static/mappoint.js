// eyetohand page, step 4: map a pixel (and z, tool angle rz, image angle) with the shown
// calibration (POST /api/calibrations/{id}/map).

import { $, setStatus } from "./dom.js";
import { api, calibrationPath } from "./http.js";
import { positionText } from "./format.js";
import { state } from "./state.js";

function onShown(view) {
  $("#map-units").textContent = `(${view.units})`;
  $("#map-rz").placeholder = view.tool_offset ? "reference" : (view.target_on_axis ? "any" : "none");
}

async function mapPoint(ev) {
  ev.preventDefault();
  if (!state.result) return;
  const u = parseFloat($("#map-u").value), v = parseFloat($("#map-v").value), zs = $("#map-z").value.trim();
  const p = { u, v };
  if (zs !== "") p.z = parseFloat(zs);
  const rzs = $("#map-rz").value.trim(), as = $("#map-angle").value.trim();
  if (rzs !== "") p.rz = parseFloat(rzs);
  if (as !== "") p.angle = parseFloat(as);
  try {
    const r = await api("POST", calibrationPath(state.result.id, "/map"), { points: [p] });
    const q = r.points[0], units = state.result.units;
    $("#map-x").textContent = positionText(q.x, units);
    $("#map-y").textContent = positionText(q.y, units);
    $("#map-zout").textContent = positionText(q.z, units);
    $("#map-x").dataset.value = q.x; $("#map-y").dataset.value = q.y; $("#map-zout").dataset.value = q.z;
    $("#map-angle-out").hidden = q.robot_angle === undefined || q.robot_angle === null;
    if (!$("#map-angle-out").hidden) $("#map-robot-angle").textContent = q.robot_angle.toFixed(3);
    if (q.inside === false) setStatus($("#map-status"), "outside the calibrated area: the mapping extrapolates there", "error");
    else setStatus($("#map-status"), q.inside ? "inside the calibrated area" : "", q.inside ? "ok" : undefined);
  } catch (e) {
    for (const id of ["#map-x", "#map-y", "#map-zout"]) $(id).textContent = "–";
    setStatus($("#map-status"), e.message, "error");
  }
}

export function wireMapPoint() {
  document.addEventListener("eyetohand:shown", (ev) => onShown(ev.detail));
  $("#map-form").addEventListener("submit", mapPoint);
}
