// eyetohand page: what the page shows and keeps.  The inputs (pairs and settings) live in the
// browser's storage; what is shown (a calibration, a running job, a cell) is in the address, so a
// reload, a bookmark or a second tab comes back to it.

import { $ } from "./dom.js";

export const state = {
  pairs: null,          // {source, units, pairs: [...]}
  features: {},
  optimizers: [],
  models: [],
  result: null,         // calibration view of the shown calibration
  job: null,            // {id, history, n, running, cell}
};

const STORE_KEY = "eyetohand.page.v1";
export const INPUTS = ["units", "model", "optimizer", "preset", "outliers", "seed", "settings"];

export function saveInputs() {
  try {
    const kept = { pairs: state.pairs };
    for (const id of INPUTS) kept[id] = $(`#${id}`).value;
    localStorage.setItem(STORE_KEY, JSON.stringify(kept));
  } catch (e) { /* storage full or off: the page works without it */ }
}

export function loadInputs() {
  try { return JSON.parse(localStorage.getItem(STORE_KEY) || "null"); } catch (e) { return null; }
}

function editAddress(edit) {
  const url = new URL(window.location.href);
  edit(url.searchParams);
  history.replaceState(null, "", url.pathname + url.search + url.hash);
}

// The result shown: `kind` "job" or "calibration" and its id, or nothing.
export function setAddress(kind, id) {
  editAddress((q) => {
    for (const k of ["job", "calibration"]) q.delete(k);
    if (kind) q.set(kind, id);
  });
}

// The cell open in the cells panel.
export function setCellAddress(name) {
  editAddress((q) => { if (name) q.set("cell", name); else q.delete("cell"); });
}
