// eyetohand page, exports: the "Deliver as" menu of step 2 (the automatic choice restricted to the
// models an export format holds exactly) and the export download of step 3
// (GET /api/calibrations/{id}/export).  What a format can hold is the service's decision: a
// refusal is shown with its message, as the page shows other errors.

import { $, el, saveBlob, setStatus } from "./dom.js";
import { calibrationPath, errorText } from "./http.js";
import { state } from "./state.js";

// The formats of GET /api/features (`export_formats`) into both menus.
export function fillExportFormats(features) {
  const formats = features.export_formats || [];
  $("#export-format").replaceChildren(...formats.map((f) => el("option", { value: f.name, text: f.name, title: f.summary })));
  $("#exportable").append(...formats.map((f) => el("option", { value: f.name, text: f.name, title: f.summary })));
  $("#export-row").hidden = formats.length === 0;
  $("#exportable-row").hidden = $("#exportable-label").hidden = formats.length === 0;
  onExportFormat();
}

function onExportFormat() {
  const format = $("#export-format").value;
  $("#export-step-label").hidden = format !== "lut";     // the library's options per format (eyetohand.exchange.export.OPTIONS)
  $("#export-z-label").hidden = format === "json";
  setStatus($("#export-status"), "");
}

function attachmentName(r, fallback) {
  const m = /filename="([^"]+)"/.exec(r.headers.get("content-disposition") || "");
  return m ? m[1] : fallback;
}

async function downloadExport() {
  if (!state.result) return;
  const format = $("#export-format").value;
  const q = new URLSearchParams({ format });
  const step = $("#export-step").value.trim(), z = $("#export-z").value.trim();
  if (format === "lut" && step !== "") q.set("step", step);
  if (format !== "json" && z !== "") q.set("z", z);
  setStatus($("#export-status"), "exporting…");
  try {
    const r = await fetch(calibrationPath(state.result.id, `/export?${q}`));
    if (!r.ok) {
      let data = null;
      try { data = await r.json(); } catch (e) { /* not JSON */ }
      setStatus($("#export-status"), errorText(r, data), "error");
      return;
    }
    const name = attachmentName(r, `eyetohand-${state.result.id}-${format}`);
    saveBlob(await r.blob(), name);
    setStatus($("#export-status"), `downloaded ${name}`, "ok");
  } catch (e) {
    setStatus($("#export-status"), e.message, "error");
  }
}

export function wireExport() {
  // the export panel speaks of the shown calibration
  document.addEventListener("eyetohand:shown", () => setStatus($("#export-status"), ""));
  $("#export-format").addEventListener("change", onExportFormat);
  $("#export-btn").addEventListener("click", downloadExport);
}
