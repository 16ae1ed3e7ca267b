// eyetohand operator page: plain JavaScript over the JSON API (native ES modules, no libraries, no
// build step).  Every number shown comes from the service; the modules only fetch, format and
// draw.  This one wires the screens together and starts the page:
//   pairs.js, detect.js  step 1, the point pairs       calibrate.js, fitness.js  step 2, the job
//   result.js, residuals.js  step 3, the result         mappoint.js  step 4       verify.js  step 5
//   cells.js, history.js, actions.js  the cells panel   export.js  exports        paper.js  comparison
//   stored.js  stored calibrations   (format.js, dom.js, plot.js, http.js, state.js: shared helpers)

import { $, setStatus } from "./dom.js";
import { api } from "./http.js";
import { setLengthRule } from "./format.js";
import { INPUTS, loadInputs, saveInputs, setAddress, state } from "./state.js";
import { usePairs, wirePairs } from "./pairs.js";
import { wireDetect } from "./detect.js";
import { fillMenus, onModel, onOptimizer, reattach, wireCalibrate } from "./calibrate.js";
import { showCalibration, wireResult } from "./result.js";
import { wireMapPoint } from "./mappoint.js";
import { wireVerify } from "./verify.js";
import { refreshStored, wireStored } from "./stored.js";
import { wireCells } from "./cells.js";
import { fillExportFormats, wireExport } from "./export.js";
import { wirePaper } from "./paper.js";

function restoreSelect(sel, value) {
  if (value != null && [...sel.options].some((o) => o.value === value)) sel.value = value;
}

// The inputs kept in the browser, then what the address shows (a job or a calibration).
async function restore() {
  const kept = loadInputs();
  if (kept) {
    for (const id of ["units", "model", "optimizer", "outliers"]) restoreSelect($(`#${id}`), kept[id]);
    onModel(); onOptimizer();
    restoreSelect($("#preset"), kept.preset);
    if (kept.seed != null) $("#seed").value = kept.seed;
    if (kept.settings != null) $("#settings").value = kept.settings;
    if (kept.pairs && Array.isArray(kept.pairs.pairs)) usePairs(kept.pairs);
  }
  const q = new URLSearchParams(window.location.search);
  if (q.get("job")) await reattach(q.get("job"));
  else if (q.get("calibration")) {
    try { await showCalibration(q.get("calibration")); }
    catch (e) { setAddress(null); setStatus($("#run-status"), `calibration ${q.get("calibration")}: ${e.message}`, "error"); }
  }
}

async function init() {
  try {
    const [health, models, optimizers, features] = await Promise.all([
      api("GET", "/api/health"), api("GET", "/api/models"), api("GET", "/api/optimizers"),
      api("GET", "/api/features")]);
    $("#health").textContent = `service ${health.version} · ${health.calibrations} stored`;
    state.models = models; state.optimizers = optimizers; state.features = features;
    setLengthRule(features.length_format);
    fillMenus(models, optimizers, features);
    fillExportFormats(features);
    $("#detect-box").hidden = !features.detect;
    $("#compare-card").hidden = !features.paper_compare;
    await restore();
  } catch (e) {
    $("#health").textContent = `service unreachable: ${e.message}`;
  }
  refreshStored();
}

wirePairs();
wireDetect();
wireCalibrate();
wireResult();
wireMapPoint();
wireVerify();
wireStored();
wireCells();
wireExport();
wirePaper();
for (const id of INPUTS) for (const ev of ["change", "input"]) $(`#${id}`).addEventListener(ev, saveInputs);
init();
