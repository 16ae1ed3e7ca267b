// eyetohand page, step 2: the model, optimizer and outlier menus (the service's registries), the
// calibration job (started, followed by its event stream or by polling, cancelled, found again
// after a reload) and its live fitness chart.

import { $, fillSelect, setStatus } from "./dom.js";
import { api } from "./http.js";
import { fmt } from "./format.js";
import { drawFitness, optimizerSummary } from "./fitness.js";
import { setAddress, state } from "./state.js";
import { showCalibration } from "./result.js";
import { refreshStored } from "./stored.js";

// The menus from GET /api/models, /api/optimizers and /api/features, preselecting the library's defaults.
export function fillMenus(models, optimizers, features) {
  const dflt = features.defaults || {};
  fillSelect($("#model"), models.map((m) => [m.kind, m.kind]), dflt.model || "paper");
  fillSelect($("#optimizer"), optimizers.map((o) => [o.name, o.name]), dflt.optimizer || "none");
  const modes = features.outliers || ["none"];
  fillSelect($("#outliers"), modes.map((m) => [m, m]), modes.includes(dflt.outliers) ? dflt.outliers : "none");
  $("#outliers-row").hidden = $("#outliers-label").hidden = modes.length < 2;
  onModel(); onOptimizer();
}

export function onModel() {
  const m = state.models.find((x) => x.kind === $("#model").value);
  $("#model-help").textContent = m ? m.summary : "";
}

export function onOptimizer() {
  const o = state.optimizers.find((x) => x.name === $("#optimizer").value);
  $("#optimizer-help").textContent = o ? o.summary : "";
  const presets = (o && o.presets) || [];
  fillSelect($("#preset"), presets.map((p) => [p, p]), presets.includes("paper") ? "paper" : presets[0]);
  $("#preset-row").hidden = $("#preset-label").hidden = presets.length === 0;
}

function requestBody() {
  const body = {
    pairs: state.pairs.pairs, units: $("#units").value, model: $("#model").value,
    optimizer: $("#optimizer").value, seed: parseInt($("#seed").value || "0", 10),
  };
  let settings = {};
  const raw = $("#settings").value.trim();
  if (raw) {
    try { settings = JSON.parse(raw); } catch (e) { throw new Error(`settings: not valid JSON (${e.message})`); }
    if (typeof settings !== "object" || Array.isArray(settings) || settings === null) throw new Error("settings: must be a JSON object");
  }
  if (!$("#preset-row").hidden && $("#preset").value && !("preset" in settings)) settings.preset = $("#preset").value;
  if (Object.keys(settings).length) body.settings = settings;
  if (!$("#outliers-row").hidden) body.outliers = $("#outliers").value;
  if ($("#exportable").value) body.exportable = $("#exportable").value;   // export.js fills the menu
  if ($("#cell").value) body.cell = $("#cell").value;      // the result becomes a version of the cell (cells.js)
  if ($("#on-axis").checked) body.target_on_axis = true;   // recorded: the map then takes any rz
  return body;
}

async function run() {
  if (!state.pairs) return;
  let body;
  try { body = requestBody(); } catch (e) { setStatus($("#run-status"), e.message, "error"); return; }
  $("#run").disabled = true;
  setStatus($("#run-status"), "queued…");
  state.job = { id: null, history: [], n: 0, cell: body.cell };
  try {
    const job = await api("POST", "/api/jobs", body);
    state.job.id = job.id;
    state.job.running = true;
    setAddress("job", job.id);
    $("#cancel").hidden = false;
    $("#fitness-box").hidden = body.optimizer !== "pso";   // a chart per generation: the PSO only
    drawFitness([], 0);
    follow(job.id);
  } catch (e) {
    setStatus($("#run-status"), e.message, "error");
    $("#run").disabled = false;
  }
}

function onJob(snap) {
  const j = state.job;
  if (!j || j.id !== snap.id) return;
  j.history = j.history.slice(0, snap.history_from).concat(snap.history);
  j.n = snap.n_generations;
  drawFitness(j.history, j.n);
  if (snap.state === "running" || snap.state === "queued") {
    const g = snap.n_generations ? `generation ${snap.generation} / ${snap.n_generations}` : snap.state;
    setStatus($("#run-status"), `${g}${snap.best != null ? ` · best fitness ${fmt(snap.best, 5)}` : ""}`);
  }
}

async function finishJob(snap) {
  $("#cancel").hidden = true;
  $("#run").disabled = false;
  if (state.job) state.job.running = false;
  if (snap.state === "done") {
    setStatus($("#run-status"), "done.", "ok");
    const view = await showCalibration(snap.result);
    setStatus($("#run-status"), `done: ${optimizerSummary(view.optimizer || {}, view.history)}` +
      (state.job && state.job.cell ? `; stored as a version of cell ${state.job.cell}.` : "."), "ok");
    refreshStored(state.job && state.job.cell);
  } else if (snap.state === "cancelled") {
    setAddress(null);
    setStatus($("#run-status"), "cancelled.", "error");
  } else if (snap.state === "interrupted") {
    setAddress(null);
    setStatus($("#run-status"), `job ${snap.id} was interrupted: the service stopped while it ran; run it again.`, "error");
  } else {
    setAddress(null);
    setStatus($("#run-status"), snap.error || "failed", "error");
  }
}

function follow(id) {
  // live progress by server-sent events; polling if the stream is not available
  if (window.EventSource) {
    const es = new EventSource(`/api/jobs/${id}/events`);
    let ended = false;
    es.addEventListener("progress", (ev) => onJob(JSON.parse(ev.data)));
    es.addEventListener("end", (ev) => {
      ended = true; es.close();
      const snap = JSON.parse(ev.data);
      state.job.history = [];
      onJob(snap); finishJob(snap);
    });
    es.onerror = () => { if (!ended) { es.close(); poll(id); } };
  } else {
    poll(id);
  }
}

async function poll(id) {
  try {
    const since = state.job ? state.job.history.length : 0;
    const snap = await api("GET", `/api/jobs/${id}?since=${since}`);
    onJob(snap);
    if (["done", "failed", "cancelled"].includes(snap.state)) {
      finishJob(await api("GET", `/api/jobs/${id}`));
    } else {
      setTimeout(() => poll(id), 250);
    }
  } catch (e) { setStatus($("#run-status"), e.message, "error"); $("#run").disabled = false; }
}

async function cancelJob() {
  if (state.job && state.job.id) {
    try { await api("DELETE", `/api/jobs/${state.job.id}`); } catch (e) { /* already over */ }
  }
}

// Back to a job after a reload: follow it while it runs, show its calibration once it is done.
export async function reattach(id) {
  let snap;
  try { snap = await api("GET", `/api/jobs/${encodeURIComponent(id)}`); }
  catch (e) { setAddress(null); setStatus($("#run-status"), `job ${id}: ${e.message}`, "error"); return; }
  state.job = { id, history: [], n: snap.n_generations, running: !["done", "failed", "cancelled", "interrupted"].includes(snap.state) };
  if (state.job.running) {
    $("#run").disabled = true;
    $("#cancel").hidden = false;
    $("#fitness-box").hidden = snap.optimizer !== "pso";
    onJob({ ...snap, history_from: 0 });
    follow(id);
  } else {
    await finishJob(snap);
  }
}

export function wireCalibrate() {
  $("#model").addEventListener("change", onModel);
  $("#optimizer").addEventListener("change", onOptimizer);
  $("#run").addEventListener("click", run);
  $("#cancel").addEventListener("click", cancelJob);
}
