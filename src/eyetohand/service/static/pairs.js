// eyetohand page, step 1: the point pairs (the paper's example, an uploaded or pasted file), parsed
// by the service with the library's loader so a bad file gets the command line's message.

import { $, setStatus } from "./dom.js";
import { api } from "./http.js";
import { fixedText, unitDecimals } from "./format.js";
import { saveInputs, state } from "./state.js";

export function usePairs(data) {
  state.pairs = data;
  if ([...$("#units").options].some((o) => o.value === data.units)) $("#units").value = data.units;
  const n = data.pairs.length;
  const range = (k, f) => {
    const v = data.pairs.map((p) => p[k]), a = Math.min(...v), b = Math.max(...v);
    return a === b ? f(a) : `${f(a)} to ${f(b)}`;
  };
  // pixels to 0.1 px, the positions to 10 µm (two decimals fewer than a mapped position's)
  const px = (x) => fixedText(x, 1), dl = Math.max(0, unitDecimals(data.units) - 2), len = (x) => fixedText(x, dl);
  const skipped = data.report && data.report.skipped;
  setStatus($("#pairs-status"), `${n} pairs loaded from ${data.source} (robot units ${data.units}): ` +
    `u ${range("u", px)} px, v ${range("v", px)} px; x ${range("x", len)}, y ${range("y", len)}, z ${range("z", len)} ${data.units}.` +
    (skipped && skipped.length ? ` Left out: ${skipped.map((s) => `${s.image} (${s.reason})`).join(", ")}.` : ""), "ok");
  $("#run").disabled = n === 0;
  if (!state.job || !state.job.running) setStatus($("#run-status"), "");
  saveInputs();
}

async function loadPaper() {
  try { usePairs(await api("GET", "/api/datasets/paper")); }
  catch (e) { setStatus($("#pairs-status"), e.message, "error"); }
}

// A refused file leaves no pairs loaded: Run must not quietly calibrate the pairs from before.
export function dropPairs(message) {
  const before = state.pairs ? state.pairs.pairs.length : 0;
  state.pairs = null;
  saveInputs();
  $("#run").disabled = true;
  setStatus($("#pairs-status"), message, "error");
  setStatus($("#run-status"), before ? `No pairs loaded: the ${before} pairs from before were dropped; ` +
    "fix the file and load it again." : "No pairs loaded yet.", "error");
}

async function parseText(text, name) {
  const body = { text, name };
  if (!/\.json$/i.test(name)) body.units = $("#units").value;    // a JSON file names its own unit
  try { usePairs(await api("POST", "/api/pairs/parse", body)); }
  catch (e) { dropPairs(e.message); }
}

async function uploadCsv(ev) {
  const f = ev.target.files[0];
  if (!f) return;
  parseText(await f.text(), f.name);
  ev.target.value = "";
}

export function wirePairs() {
  $("#load-paper").addEventListener("click", loadPaper);
  $("#csv-file").addEventListener("change", uploadCsv);
  $("#toggle-paste").addEventListener("click", () => { $("#paste-box").hidden = !$("#paste-box").hidden; });
  $("#parse-paste").addEventListener("click", () => parseText($("#paste-text").value, "pasted.csv"));
  $("#units").addEventListener("change", () => { if (state.pairs) usePairs({ ...state.pairs, units: $("#units").value }); });
}
