// eyetohand page: the list of stored calibrations (GET /api/calibrations), each to open or delete.
// A change to it is announced as the event "eyetohand:stored" (detail: {cell}, the cell that got a
// new version), which the cells panel follows.

import { $, el, setStatus } from "./dom.js";
import { api } from "./http.js";
import { lengthText } from "./format.js";
import { state } from "./state.js";
import { showCalibration } from "./result.js";
import { confirmDelete } from "./actions.js";

// The stored calibrations changed (a fit, a delete): the list, and (unless `tell` is false) the cells panel.
export async function refreshStored(cell, tell = true) {
  if (tell) document.dispatchEvent(new CustomEvent("eyetohand:stored", { detail: { cell: cell || null } }));
  try {
    const list = await api("GET", "/api/calibrations");
    $("#stored tbody").replaceChildren(...list.map(storedRow));
    $("#stored-status").textContent = list.length ? "" : "none yet";
    $("#health").textContent = $("#health").textContent.replace(/\d+ stored/, `${list.length} stored`);
    markStored();
  } catch (e) { $("#stored-status").textContent = e.message; }
}

function storedRow(c) {
  const open = el("button", { type: "button", class: "secondary small", text: "open" });
  open.addEventListener("click", () => { state.job = null; showCalibration(c.id).catch((e) => setStatus($("#stored-status"), e.message, "error")); });
  const del = el("button", { type: "button", class: "secondary small", text: "delete" });
  // the dialog of actions.js names the cell whose map it changes, and refuses the active version
  del.addEventListener("click", async () => { if (await confirmDelete(c.id, $("#stored-status"))) refreshStored(); });
  return el("tr", { "data-id": c.id }, el("td", { class: "mono", text: c.id }), el("td", { text: (c.created || "").replace("T", " ").replace("+00:00", " UTC") }),
    el("td", { text: c.model || "?" }), el("td", { text: c.optimizer || "" }), el("td", { text: c.n ?? "" }),
    el("td", { text: expectedText(c) }), el("td", {}, open, " ", del));
}

// A stored calibration's one error figure, as the registry gives it: the expected error on new
// points and how it was obtained, else the training rms labelled as such.
export function expectedText(c, withUnits = true) {
  const u = withUnits ? ` ${c.units}` : "";
  if (c.expected_rms != null) return `${lengthText(c.expected_rms, c.units, c.expected_rms)}${u} (${c.expected_how})`;
  if (c.rms != null) return `training rms ${lengthText(c.rms, c.units, c.rms)}${u}, no held-out estimate`;
  return c.error || "";
}

function markStored() {
  for (const tr of document.querySelectorAll("#stored tbody tr"))
    tr.classList.toggle("current", !!state.result && tr.dataset.id === state.result.id);
}

export function wireStored() {
  document.addEventListener("eyetohand:shown", markStored);
}
