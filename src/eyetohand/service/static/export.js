// eyetohand operator page, exports: the "Deliver as" menu of step 2 (the automatic choice restricted
// to the models an export format holds exactly) and the export download of step 3
// (GET /api/calibrations/{id}/export).  A plain script loaded after app.js; it uses app.js's helpers
// ($, el, api, setStatus) and its state.result.  What a format can hold is the service's decision:
// a refusal is shown with its message, as the page shows other errors.
"use strict";

async function initExport() {
  let features;
  try { features = await api("GET", "/api/features"); } catch (e) { return; }   // app.js says unreachable
  const formats = features.export_formats || [];
  $("#export-format").replaceChildren(...formats.map((f) => el("option", { value: f.name, text: f.name, title: f.summary })));
  $("#exportable").append(...formats.map((f) => el("option", { value: f.name, text: f.name, title: f.summary })));
  $("#export-row").hidden = formats.length === 0;
  $("#exportable-row").hidden = $("#exportable-label").hidden = formats.length === 0;
  onExportFormat();
}

function onExportFormat() {
  const fmt = $("#export-format").value;
  $("#export-step-label").hidden = fmt !== "lut";     // the library's options per format (eyetohand.exchange.export.OPTIONS)
  $("#export-z-label").hidden = fmt === "json";
  setStatus($("#export-status"), "");
}

function attachmentName(r, fallback) {
  const m = /filename="([^"]+)"/.exec(r.headers.get("content-disposition") || "");
  return m ? m[1] : fallback;
}

async function downloadExport() {
  if (!state.result) return;
  const fmt = $("#export-format").value;
  const q = new URLSearchParams({ format: fmt });
  const step = $("#export-step").value.trim(), z = $("#export-z").value.trim();
  if (fmt === "lut" && step !== "") q.set("step", step);
  if (fmt !== "json" && z !== "") q.set("z", z);
  setStatus($("#export-status"), "exporting…");
  try {
    const r = await fetch(`/api/calibrations/${encodeURIComponent(state.result.id)}/export?${q}`);
    if (!r.ok) {
      let msg = `${r.status} ${r.statusText}`;
      try { const d = await r.json(); if (d && d.detail) msg = typeof d.detail === "string" ? d.detail : JSON.stringify(d.detail); } catch (e) { /* not JSON */ }
      setStatus($("#export-status"), msg, "error");
      return;
    }
    const name = attachmentName(r, `eyetohand-${state.result.id}-${fmt}`);
    const url = URL.createObjectURL(await r.blob());
    const a = el("a", { href: url, download: name });
    document.body.append(a); a.click(); a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 5000);
    setStatus($("#export-status"), `downloaded ${name}`, "ok");
  } catch (e) {
    setStatus($("#export-status"), e.message, "error");
  }
}

document.addEventListener("DOMContentLoaded", () => {
  $("#export-format").addEventListener("change", onExportFormat);
  $("#export-btn").addEventListener("click", downloadExport);
  initExport();
});
