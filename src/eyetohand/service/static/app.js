// eyetohand operator page: plain JavaScript over the JSON API (no libraries).
// Every number shown comes from the service; this file only fetches, formats and draws.
"use strict";

const $ = (sel) => document.querySelector(sel);
const SVGNS = "http://www.w3.org/2000/svg";

const state = {
  pairs: null,          // {source, units, pairs: [...]}
  features: {},
  optimizers: [],
  models: [],
  result: null,         // calibration view of the shown calibration
  job: null,            // {id, history, events}
};

// ------------------------------------------------------------------ API

// Who makes a change, for the registry's audit log (X-Eyetohand-User; set in the cells panel):
// without it the service logs the client's address.
const ACTOR_KEY = "eyetohand.page.actor";
function actorName() {
  try { return localStorage.getItem(ACTOR_KEY) || ""; } catch (e) { return ""; }
}

async function api(method, path, body) {
  const opts = { method, headers: {} };
  if (method !== "GET" && actorName()) opts.headers["x-eyetohand-user"] = actorName();
  if (body !== undefined) {
    opts.headers["content-type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  const r = await fetch(path, opts);
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (e) { data = { detail: text }; }
  if (!r.ok) {
    const msg = data && data.detail ? data.detail : `${r.status} ${r.statusText}`;
    const err = new Error(typeof msg === "string" ? msg : JSON.stringify(msg));
    err.status = r.status;
    throw err;
  }
  return data;
}

function setStatus(el, text, kind) {
  el.textContent = text || "";
  el.classList.remove("error", "ok");
  if (kind) el.classList.add(kind);
}

// ------------------------------------------------------------------ kept across a reload
// The inputs (pairs and settings) live in the page's storage; what is shown (a calibration or a
// running job) is in the address, so a reload, a bookmark or a second tab comes back to it.
const STORE_KEY = "eyetohand.page.v1";
const INPUTS = ["units", "model", "optimizer", "preset", "outliers", "seed", "settings"];

function saveInputs() {
  try {
    const kept = { pairs: state.pairs };
    for (const id of INPUTS) kept[id] = $(`#${id}`).value;
    localStorage.setItem(STORE_KEY, JSON.stringify(kept));
  } catch (e) { /* storage full or off: the page works without it */ }
}

function loadInputs() {
  try { return JSON.parse(localStorage.getItem(STORE_KEY) || "null"); } catch (e) { return null; }
}

function setAddress(kind, id) {
  const url = new URL(window.location.href);
  for (const k of ["job", "calibration"]) url.searchParams.delete(k);
  if (kind) url.searchParams.set(kind, id);
  history.replaceState(null, "", url.pathname + url.search + url.hash);
}

function restoreSelect(sel, value) {
  if (value != null && [...sel.options].some((o) => o.value === value)) sel.value = value;
}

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

// Back to a job after a reload: follow it while it runs, show its calibration once it is done.
async function reattach(id) {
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

// ------------------------------------------------------------------ formatting

function fmt(x, digits = 4) {
  if (x === null || x === undefined || Number.isNaN(x)) return "–";
  if (typeof x !== "number") return String(x);
  if (Number.isInteger(x) && Math.abs(x) < 1e9) return String(x);
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return x.toExponential(digits - 1);
  return x.toFixed(digits);
}

// Lengths: a fixed number of decimals per column, from the unit and the noise, never exponents.
// Before a calibration, the unit alone: 0.1 µm in every unit (eyetohand.core.units.UNIT_TO_MM).
const UNIT_DECIMALS = { um: 1, mm: 4, cm: 5, m: 7, in: 5 };

function unitDecimals(units) { return UNIT_DECIMALS[units] ?? 4; }

// Decimals for a calibration's lengths: two significant digits of its noise (or its expected
// error on new points, or rms), at most two more than the unit's own.
function lengthDecimals(view) {
  if (view.__dec !== undefined) return view.__dec;
  const d = view.diagnostics || {}, m = view.metrics || {}, e = view.expected_error || {};
  const scale = [d.noise_sigma, e.rms, m.rms].find((x) => typeof x === "number" && x > 0);
  const top = unitDecimals(view.units) + 2;
  const dec = scale ? Math.max(0, Math.min(top, 1 - Math.floor(Math.log10(scale)) + 1)) : unitDecimals(view.units);
  Object.defineProperty(view, "__dec", { value: dec, enumerable: false });
  return dec;
}

function fmtLen(x, view) {
  if (x === null || x === undefined || !Number.isFinite(x)) return "–";
  const dec = typeof view === "number" ? view : lengthDecimals(view);
  const s = x.toFixed(dec);
  return /^-0\.?0*$/.test(s) ? s.slice(1) : s;
}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v; else if (k === "text") e.textContent = v; else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

function svg(tag, attrs = {}) {
  const e = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  return e;
}

function niceTicks(lo, hi, n = 5) {
  const span = hi - lo || Math.abs(hi) || 1;
  const step0 = span / n;
  const mag = Math.pow(10, Math.floor(Math.log10(step0)));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => span / s <= n) || 10 * mag;
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + step * 1e-9; t += step) out.push(+t.toPrecision(12));
  out.step = step;
  return out;
}

function tickLabel(t, step) {
  // enough decimals to tell neighbouring ticks apart
  const d = Math.max(0, Math.min(12, -Math.floor(Math.log10(step) + 1e-9)));
  const a = Math.abs(t);
  return a !== 0 && (a >= 1e6 || a < 1e-4) ? t.toExponential(2) : t.toFixed(d);
}

function tableFrom(rows, columns, opts = {}) {
  const t = el("table", { class: "data" });
  const head = el("tr");
  for (const c of columns) head.append(el("th", { text: c.label || c.key }));
  t.append(el("thead", {}, head));
  const body = el("tbody");
  for (const r of rows) {
    const tr = el("tr");
    if (opts.rowClass) { const c = opts.rowClass(r); if (c) tr.className = c; }
    for (const c of columns) {
      const v = r[c.key];
      tr.append(el("td", { text: c.format ? c.format(v, r) : (typeof v === "number" ? fmt(v) : (v ?? "")) }));
    }
    body.append(tr);
  }
  t.append(body);
  return t;
}

// ------------------------------------------------------------------ start-up

async function init() {
  try {
    const [health, models, optimizers, features] = await Promise.all([
      api("GET", "/api/health"), api("GET", "/api/models"), api("GET", "/api/optimizers"),
      api("GET", "/api/features")]);
    $("#health").textContent = `service ${health.version} · ${health.calibrations} stored`;
    state.models = models; state.optimizers = optimizers; state.features = features;
    const dflt = features.defaults || {};
    fillSelect($("#model"), models.map((m) => [m.kind, m.kind]), dflt.model || "paper");
    fillSelect($("#optimizer"), optimizers.map((o) => [o.name, o.name]), dflt.optimizer || "none");
    const modes = features.outliers || ["none"];
    fillSelect($("#outliers"), modes.map((m) => [m, m]), modes.includes(dflt.outliers) ? dflt.outliers : "none");
    $("#outliers-row").hidden = $("#outliers-label").hidden = modes.length < 2;
    $("#detect-box").hidden = !features.detect;
    $("#compare-card").hidden = !features.paper_compare;
    onModel(); onOptimizer();
    await restore();
  } catch (e) {
    $("#health").textContent = `service unreachable: ${e.message}`;
  }
  refreshStored();
}

function fillSelect(sel, items, preferred) {
  sel.replaceChildren(...items.map(([v, label]) => el("option", { value: v, text: label })));
  if (items.some(([v]) => v === preferred)) sel.value = preferred;
}

function onModel() {
  const m = state.models.find((x) => x.kind === $("#model").value);
  $("#model-help").textContent = m ? m.summary : "";
}

function onOptimizer() {
  const o = state.optimizers.find((x) => x.name === $("#optimizer").value);
  $("#optimizer-help").textContent = o ? o.summary : "";
  const presets = (o && o.presets) || [];
  fillSelect($("#preset"), presets.map((p) => [p, p]), presets.includes("paper") ? "paper" : presets[0]);
  $("#preset-row").hidden = $("#preset-label").hidden = presets.length === 0;
}

// ------------------------------------------------------------------ pairs

function usePairs(data) {
  state.pairs = data;
  if ([...$("#units").options].some((o) => o.value === data.units)) $("#units").value = data.units;
  const n = data.pairs.length;
  const range = (k) => { const v = data.pairs.map((p) => p[k]); return [Math.min(...v), Math.max(...v)]; };
  const r = (k, d) => { const [a, b] = range(k); const f = (x) => fmtLen(x, d); return a === b ? f(a) : `${f(a)} to ${f(b)}`; };
  const dl = Math.max(0, unitDecimals(data.units) - 2);
  setStatus($("#pairs-status"), `${n} pairs loaded from ${data.source} (robot units ${data.units}): ` +
    `u ${r("u", 1)} px, v ${r("v", 1)} px; x ${r("x", dl)}, y ${r("y", dl)}, z ${r("z", dl)} ${data.units}.` +
    (data.report && data.report.skipped && data.report.skipped.length
      ? ` Left out: ${data.report.skipped.map((s) => `${s.image} (${s.reason})`).join(", ")}.` : ""), "ok");
  $("#run").disabled = n === 0;
  if (!state.job || !state.job.running) setStatus($("#run-status"), "");
  saveInputs();
}

async function loadPaper() {
  try { usePairs(await api("GET", "/api/datasets/paper")); }
  catch (e) { setStatus($("#pairs-status"), e.message, "error"); }
}

// A refused file leaves no pairs loaded: Run must not quietly calibrate the pairs from before.
function dropPairs(message) {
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

async function detectImages(ev) {
  ev.preventDefault();
  const images = $("#det-images").files, robot = $("#det-robot").files[0];
  if (!images.length || !robot) { setStatus($("#pairs-status"), "choose the images and the robot log first", "error"); return; }
  // say which file is in the wrong field before sending (the server would only see "no images")
  // eyetohand.imaging.detect.IMAGE_EXTENSIONS (tests/test_browser.py checks the copy against it)
  const exts = IMAGE_EXTENSIONS;
  const isImage = (f) => exts.some((x) => f.name.toLowerCase().endsWith(x));
  const notImages = [...images].filter((f) => !isImage(f)).map((f) => f.name);
  if (notImages.length) {
    dropPairs(`${notImages.join(", ")}: not ${notImages.length > 1 ? "images" : "an image"} (Images takes ` +
      `${exts.join(", ")} files)${notImages.some((n) => /\.(csv|txt)$/i.test(n)) ? "; a robot log goes in Robot log CSV" : ""}.`);
    return;
  }
  if (isImage(robot)) { dropPairs(`${robot.name}: an image, not a robot log; Robot log CSV takes the CSV with columns image,x,y,z.`); return; }
  const form = new FormData();
  for (const f of images) form.append("images", f, f.name);
  form.append("robot", robot, robot.name);
  form.append("units", $("#units").value);
  setStatus($("#pairs-status"), `detecting the target in ${images.length} images…`);
  try {
    const r = await fetch("/api/detect", { method: "POST", body: form });
    const data = await r.json();
    if (!r.ok) throw new Error(data.detail || r.statusText);
    usePairs(data);
    drawDetections([...images], data.detections || []);
  } catch (e) { dropPairs(e.message); }
}

// Each uploaded image with what detection found drawn over it (pixel (0, 0) is the centre of the
// top-left pixel, docs/conventions.md, so the image spans -0.5 .. width - 0.5).
const IMAGE_EXTENSIONS = [".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"];
let detectionUrls = [];
async function drawDetections(files, detections) {
  for (const u of detectionUrls) URL.revokeObjectURL(u);
  detectionUrls = [];
  const figs = [];
  for (const [i, d] of detections.entries()) {
    const file = files.find((f) => f.name === d.image) || files[i];
    const fig = el("figure", { class: "det", "data-image": d.image });
    const s = svg("svg", { role: "img", "aria-label": `${d.image}: ${d.status}` });
    let w = 640, h = 480;
    if (file) {
      const url = URL.createObjectURL(file);
      detectionUrls.push(url);
      const img = new Image();
      img.src = url;
      try { await img.decode(); w = img.naturalWidth || w; h = img.naturalHeight || h; } catch (e) { /* not displayable */ }
      s.append(svg("image", { href: url, x: -0.5, y: -0.5, width: w, height: h }));
    }
    s.setAttribute("viewBox", `-0.5 -0.5 ${w} ${h}`);
    const found = d.u != null && d.v != null;
    if (found) {
      const r = d.radius || 0.02 * Math.max(w, h), sw = Math.max(1.5, Math.max(w, h) / 250);
      s.append(svg("circle", { cx: d.u, cy: d.v, r, fill: "none", stroke: "#ff1744", "stroke-width": sw, class: "det-circle" }));
      s.append(svg("path", { d: `M${d.u - r / 2},${d.v}H${d.u + r / 2}M${d.u},${d.v - r / 2}V${d.v + r / 2}`,
                             stroke: "#ff1744", "stroke-width": sw }));
    }
    fig.append(s, el("figcaption", { class: found ? "small" : "small flag",
      text: found ? `${d.image}: (u, v) = (${fmt(d.u, 2)}, ${fmt(d.v, 2)}) px${d.radius ? `, radius ${fmt(d.radius, 1)} px` : ""}`
                  : `${d.image}: ${d.status}${d.message ? ` (${d.message})` : ""}` }));
    figs.push(fig);
  }
  $("#detect-overlay").replaceChildren(...figs);
  $("#detect-overlay").hidden = figs.length === 0;
}

// ------------------------------------------------------------------ calibrate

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

// What the optimizer really did, from the calibration view's optimizer record (status as in
// eyetohand's OptimizeResult: lsq 4 = the linear fit is already the least-squares minimum).
function optimizerSummary(o, history) {
  // fixed notation, six significant digits or as many more as it takes to tell start and end apart
  const a = o.fitness_start, b = o.fitness;
  let dec = Number.isFinite(b) && b > 0 ? Math.max(0, Math.min(14, 5 - Math.floor(Math.log10(b)))) : 4;
  while (Number.isFinite(a) && Number.isFinite(b) && a !== b && a.toFixed(dec) === b.toFixed(dec) && dec < 14) dec++;
  const f = (x) => (Number.isFinite(x) ? x.toFixed(dec) : fmt(x));
  const change = `fitness ${f(a)} → ${f(b)}`;
  if (!o.name || o.name === "none") return "no optimizer: the linear fit is kept";
  if (o.name === "lsq") {
    if (o.status === 4) return "least squares: the linear fit is already the least-squares minimum";
    return o.success ? `least squares: converged in ${o.nfev} evaluations, ${change}`
                     : `least squares: stopped after ${o.nfev} evaluations (${o.message}), ${change}`;
  }
  if (o.name === "pso") {
    const n = (history || []).length;
    return `hybrid PSO: ${o.message || `${n} generations`} (${n} generations, ${o.nfev} evaluations), ${change}`;
  }
  return `${o.name}: ${o.message || (o.success ? "done" : "failed")} (${o.nfev} evaluations), ${change}`;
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

// ------------------------------------------------------------------ plots

function drawFitness(history, nGen) {
  const W = 1000, H = 264, R = 16, T = 26, B = 44;
  const n = Math.max(nGen || 0, history.length, 1);
  const vals = history.filter((v) => v > 0);
  let lo = vals.length ? Math.min(...vals) : 0.1, hi = vals.length ? Math.max(...vals) : 1;
  const logy = vals.length > 1 && hi / lo > 20;
  const f = logy ? Math.log10 : (v) => v;
  let ylo = f(lo), yhi = f(hi);
  if (yhi - ylo < 1e-12 * Math.max(1, Math.abs(yhi))) { const d = Math.abs(yhi) * 1e-6 || 0.05; ylo -= d; yhi += d; }
  const pad = (yhi - ylo) * 0.08; ylo -= pad; yhi += pad;
  const yt = logy ? niceTicks(Math.ceil(ylo), Math.floor(yhi)).filter(Number.isInteger).map((e) => Math.pow(10, e))
                  : niceTicks(ylo, yhi, 4);
  const labels = yt.map((t) => (logy ? t.toExponential(0) : tickLabel(t, yt.step)));
  const L = 18 + 8.5 * Math.max(4, ...labels.map((x) => x.length));   // ~8 units per 13-unit digit
  const s = svg("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": "fitness per generation" });
  const X = (g) => L + (W - L - R) * (g / n), Y = (v) => T + (H - T - B) * (1 - (f(v) - ylo) / (yhi - ylo));
  axes(s, W, H, L, R, T, B);
  for (const t of niceTicks(0, n)) {
    s.append(svg("line", { x1: X(t), x2: X(t), y1: H - B, y2: H - B + 4, stroke: "#5f6b7a" }));
    const nearEnd = X(t) + 4.5 * String(t).length > W - 2;      // keep the last label inside the plot
    s.append(text(nearEnd ? W - 2 : X(t), H - B + 17, String(t), nearEnd ? "end" : "middle", undefined, 13));
  }
  yt.forEach((t, i) => {
    const y = Y(t);
    if (y < T - 1 || y > H - B + 1) return;
    s.append(svg("line", { x1: L, x2: W - R, y1: y, y2: y, stroke: "#e6e9ee" }));
    s.append(text(L - 6, y + 4, labels[i], "end", undefined, 13));
  });
  s.append(text(W - R, H - 8, "generation", "end", undefined, 13));
  s.append(text(L, T - 9, `best fitness${logy ? " (log scale)" : ""}` +
    (history.length ? ` · now ${fmt(history[history.length - 1], 7)}` : ""), "start", undefined, 13));
  if (history.length) {
    const pts = history.map((v, i) => `${X(i + 1).toFixed(1)},${Y(Math.max(v, lo)).toFixed(1)}`).join(" ");
    s.append(svg("polyline", { points: pts, fill: "none", stroke: "#1f6feb", "stroke-width": 2.2, class: "fitness-line" }));
  }
  $("#fitness-plot").replaceChildren(s);
}

function axes(s, W, H, L, R, T, B) {
  s.append(svg("rect", { x: L, y: T, width: W - L - R, height: H - T - B, fill: "#fff", stroke: "#c3cad3" }));
}

function text(x, y, str, anchor = "start", transform, size = 11) {
  const t = svg("text", { x, y, "font-size": size, fill: "#5f6b7a", "text-anchor": anchor });
  if (transform) t.setAttribute("transform", transform);
  t.textContent = str;
  return t;
}

function convexHull(points) {
  // Andrew's monotone chain on [u, v] (drawing only)
  const p = points.map((q) => [q[0], q[1]]).sort((a, b) => a[0] - b[0] || a[1] - b[1]);
  if (p.length < 3) return p;
  const cross = (o, a, b) => (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
  const lower = [], upper = [];
  for (const q of p) { while (lower.length >= 2 && cross(lower[lower.length - 2], lower[lower.length - 1], q) <= 0) lower.pop(); lower.push(q); }
  for (const q of p.slice().reverse()) { while (upper.length >= 2 && cross(upper[upper.length - 2], upper[upper.length - 1], q) <= 0) upper.pop(); upper.push(q); }
  return lower.slice(0, -1).concat(upper.slice(0, -1));
}

function drawResiduals(view) {
  const rows = view.residuals;
  const W = 640, H = 480, M = 44;
  let umin = Math.min(...rows.map((r) => r.u)), umax = Math.max(...rows.map((r) => r.u));
  let vmin = Math.min(...rows.map((r) => r.v)), vmax = Math.max(...rows.map((r) => r.v));
  const span = Math.max(umax - umin, vmax - vmin, 1);
  umin -= 0.08 * span; umax += 0.08 * span; vmin -= 0.08 * span; vmax += 0.08 * span;
  const k = Math.min((W - 2 * M) / (umax - umin), (H - 2 * M) / (vmax - vmin));
  const ox = M + ((W - 2 * M) - k * (umax - umin)) / 2, oy = M + ((H - 2 * M) - k * (vmax - vmin)) / 2;
  const X = (u) => ox + k * (u - umin), Y = (v) => oy + k * (v - vmin);   // v down, as in the image
  const s = svg("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": "residual vectors over the image", id: "residual-svg" });
  const defs = svg("defs");
  for (const [id, color] of [["arrow", "#c62828"], ["arrow-out", "#8e24aa"]]) {
    const m = svg("marker", { id, viewBox: "0 0 10 10", refX: 9, refY: 5, markerWidth: 6, markerHeight: 6, orient: "auto-start-reverse" });
    m.append(svg("path", { d: "M0,0 L10,5 L0,10 z", fill: color }));
    defs.append(m);
  }
  s.append(defs);
  s.append(svg("rect", { x: X(umin), y: Y(vmin), width: k * (umax - umin), height: k * (vmax - vmin), fill: "#fff", stroke: "#c3cad3" }));
  for (const t of niceTicks(umin, umax, 6)) {
    s.append(svg("line", { x1: X(t), x2: X(t), y1: Y(vmin), y2: Y(vmax), stroke: "#eef1f4" }));
    s.append(text(X(t), Y(vmin) - 5, String(t), "middle"));
  }
  for (const t of niceTicks(vmin, vmax, 5)) {
    s.append(svg("line", { x1: X(umin), x2: X(umax), y1: Y(t), y2: Y(t), stroke: "#eef1f4" }));
    s.append(text(X(umin) - 5, Y(t) + 4, String(t), "end"));
  }
  s.append(text(X(umax), Y(vmin) - 18, "u (px) →", "end"));
  s.append(text(X(umin) - 5, Y(vmax) + 16, "v ↓", "end"));
  const dh = view.diagnostics && view.diagnostics.hull;
  const hull = Array.isArray(dh) && dh.length >= 3 ? dh : convexHull(rows.filter((r) => !r.outlier).map((r) => [r.u, r.v]));
  if (hull.length >= 3) {
    s.append(svg("polygon", { points: hull.map(([u, v]) => `${X(u)},${Y(v)}`).join(" "), fill: "rgba(31,111,235,0.07)",
                              stroke: "#1f6feb", "stroke-dasharray": "5 4", class: "hull" }));
  }
  // arrows: the residual shown as the pixel shift it corresponds to (du, dv), scaled to the inliers;
  // outliers are drawn as directions only (a fixed length), as the CLI report does, so that a few
  // gross errors do not shrink every inlier to an arrowhead
  const shift = (r) => Math.hypot(r.du, r.dv);
  const inl = rows.filter((r) => !r.outlier && Number.isFinite(shift(r)));
  const maxLen = Math.max(...(inl.length ? inl : rows).map(shift).filter(Number.isFinite), 1e-300);
  const arrowPx = 0.09 * Math.max(W, H);               // drawing units of the longest inlier arrow
  const scale = arrowPx / k / maxLen;   // pixels of the image per pixel of residual
  for (const r of rows) {
    const x = X(r.u), y = Y(r.v);
    const g = svg("g", { class: r.outlier ? "pt outlier" : "pt" });
    const title = svg("title"); title.textContent = `${r.id}: |e| = ${fmtLen(r.norm, view)} ${view.units}${r.outlier ? " (outlier, direction only)" : ""}`;
    g.append(title);
    const d = shift(r);
    if (Number.isFinite(d) && d > 0) {
      const [x2, y2] = r.outlier ? [x + arrowPx * r.du / d, y + arrowPx * r.dv / d]
                                 : [X(r.u + scale * r.du), Y(r.v + scale * r.dv)];
      const line = svg("line", { x1: x, y1: y, x2, y2, stroke: r.outlier ? "#8e24aa" : "#c62828", "stroke-width": 1.8,
                                 "marker-end": `url(#${r.outlier ? "arrow-out" : "arrow"})` });
      if (r.outlier) { line.setAttribute("stroke-dasharray", "4 3"); line.setAttribute("class", "dir-only"); }
      g.append(line);
    }
    const label = svg("text", { x: x + 6, y: y - 5, "font-size": 10, fill: "#8a94a3", class: "pt-id" });
    label.textContent = r.id;
    g.append(label);
    g.append(svg("circle", { cx: x, cy: y, r: r.outlier ? 5 : 3.5, fill: r.outlier ? "#fff" : "#17202c",
                             stroke: r.outlier ? "#8e24aa" : "none", "stroke-width": 2 }));
    s.append(g);
  }
  $("#residual-plot").replaceChildren(s);
  const pool = inl.length ? inl : rows;
  const worst = pool.reduce((a, b) => (b.norm > a.norm ? b : a), pool[0]);
  const outs = rows.filter((r) => r.outlier);
  $("#plot-legend").textContent =
    `Dots: calibration pixels; dashed: their convex hull (the calibrated area). Arrows: each pair's ` +
    `${view.residual_kind === "leave-one-out" ? "leave-one-out" : "training"} residual ` +
    `as the pixel shift it corresponds to, magnified ${+scale.toPrecision(3)}×; the longest${outs.length ? " inlier" : ""} ` +
    `(pair ${worst.id}) is ${fmtLen(worst.norm, view)} ${view.units}.` +
    (outs.length ? ` Purple dashed: the ${outs.length} rejected outliers, directions only (not to scale; ` +
      `up to ${fmtLen(Math.max(...outs.map((r) => r.norm)), view)} ${view.units}).` : "");
}

// ------------------------------------------------------------------ results

function residualKindText(view) {
  return view.residual_kind === "leave-one-out"
    ? "Each pair as the fit to the other pairs maps it (closed-form leave-one-out): a residual-corrected model " +
      "nearly interpolates its own pairs, so its training residuals say nothing about new points."
    : "The fit's own residuals on its pairs (training residuals: smaller than the error on new points).";
}

async function showCalibration(id) {
  const view = await api("GET", `/api/calibrations/${encodeURIComponent(id)}/result`);
  state.result = view;
  setAddress("calibration", view.id);
  $("#results-card").hidden = false;
  $("#map-card").hidden = false;
  showVerifyCard(view);
  $("#result-id").textContent = view.id;
  setStatus($("#export-status"), "");      // the export panel (export.js) speaks of the shown calibration
  $("#map-units").textContent = `(${view.units})`;
  const m = view.metrics, u = view.units, o = view.optimizer || {}, d = view.diagnostics || {};
  const e = view.expected_error || {};
  const L = (x) => fmtLen(x, view);
  // the training residuals at their own size: a smoother's are far below its error on new points
  const T = (x) => fmtLen(x, { units: u, metrics: { rms: m.rms } });
  const how = [e.how, e.se != null ? `se ${L(e.se)} ${u}` : "", e.max != null ? `largest held-out ${L(e.max)} ${u}` : "",
               e.note || ""].filter((x) => x).join("; ");
  const rows = [
    ["model", [`${view.model} (${view.size})`, "model"]],
    ["optimizer", `${o.name || "none"}${o.settings && o.settings.preset ? ` (preset ${o.settings.preset})` : ""}, seed ${o.seed}`],
    ["pairs", String(m.n)],
    e.rms != null ? ["expected error on new points", [`${L(e.rms)} ${u} rms`, "expected"]]
                  : ["expected error on new points", ["no held-out estimate", "expected"]],
    ["obtained by", [how, "how"]],
    ["training residuals", [`rms ${T(m.rms)} ${u}, mean ${T(m.mean)} ${u}, max ${T(m.max)} ${u} on the pairs fitted`, "training"]],
  ];
  rows.push(["what it did", [optimizerSummary(o, view.history), "optimizer"]]);
  const sel = d.selection;
  const unc = d.uncertainty || {};
  if (typeof d.noise_sigma === "number") rows.push(["noise sigma", `${L(d.noise_sigma)} ${u}${d.dof != null ? ` (${d.dof} dof)` : ""}`]);
  if (typeof unc.predicted_error_rms_at_pairs === "number")
    rows.push(["predicted 1σ error", `${L(unc.predicted_error_rms_at_pairs)} ${u} rms at the pairs, max ${L(unc.predicted_error_max_at_pairs)} ${u}`]);
  if (typeof d.condition_number === "number") rows.push(["condition number", fmt(d.condition_number, 3)]);
  const to = view.tool_offset;
  if (to && Array.isArray(to.offset)) {
    const sd = Array.isArray(to.cov) ? [Math.sqrt(Math.max(to.cov[0][0], 0)), Math.sqrt(Math.max(to.cov[1][1], 0))] : [NaN, NaN];
    rows.push(["tool offset", [`dx ${L(to.offset[0])} ± ${L(sd[0])}, dy ${L(to.offset[1])} ± ${L(sd[1])} ${u}, ` +
      `radius ${L(to.radius)} ${u} (${to.angles.length} tool angles; map without rz commands rz = ${fmt(to.rz_ref)})`, "tool-offset"]]);
  } else if (view.tool_angle) {
    // the library's own line (the declared on-axis target, or the pairs' one angle)
    rows.push(["tool angle", [view.tool_angle.replace(/^tool angle: /, ""), "tool-angle"]]);
  }
  $("#map-rz").placeholder = to ? "reference" : (view.target_on_axis ? "any" : "none");
  const rejected = (d.outliers && d.outliers.rejected) || [];
  rows.push(["outliers", rejected.length ? `${rejected.length} rejected` : (d.outliers ? "none rejected" : "not checked")]);
  const skip = ["selection", "outliers", "condition_number", "cv", "noise_sigma", "dof", "uncertainty", "hull", "warnings"];
  for (const [k, v] of Object.entries(d)) {
    if (skip.includes(k)) continue;
    if (typeof v === "number" || typeof v === "string") rows.push([k.replace(/_/g, " "), typeof v === "number" ? fmt(v) : v]);
  }
  const warns = Array.isArray(d.warnings) ? d.warnings : [];
  for (const w of warns) rows.push(["warning", [typeof w === "string" ? w : JSON.stringify(w), "warning"]]);
  const tb = $("#summary tbody");
  tb.replaceChildren(...rows.map(([k, v]) => {
    const td = el("td");
    if (Array.isArray(v)) {
      if (v[1] !== "warning") td.id = `sum-${v[1]}`;
      td.textContent = v[0];
      if (v[1] === "expected") td.className = "big";
      if (v[1] === "warning") td.className = "flag";
    }
    else td.textContent = v;
    return el("tr", {}, el("td", { text: k }), td);
  }));
  // model selection table
  $("#selection-box").hidden = !(sel && Array.isArray(sel.candidates));
  if (sel && Array.isArray(sel.candidates)) {
    // training rms at the decimals of the smallest one (a smoother's is far below the others')
    const trains = sel.candidates.map((c) => c.train_rms).filter((x) => typeof x === "number" && x > 0);
    const trainL = (x) => fmtLen(x, { units: u, metrics: { rms: trains.length ? Math.min(...trains) : m.rms } });
    const t = tableFrom(sel.candidates, [
      // a smoother's size is its effective number of parameters (dof), as in the CLI's table
      { key: "model" }, { key: "n_params", label: "params", format: (v, r) => (r.dof != null ? r.dof.toFixed(1) : String(v)) },
      { key: "cv_rms", label: `CV rms (${u})`, format: L }, { key: "cv_se", label: `± se (${u})`, format: L },
      { key: "train_rms", label: `train rms (${u})`, format: trainL }, { key: "max", label: `max (${u})`, format: L },
      { key: "note", label: "note", format: (v) => v || "" }],
      { rowClass: (r) => (r.model === sel.chosen ? "current" : "") });
    $("#selection").replaceChildren(el("p", { class: "muted small", text: sel.reason || "" }), el("div", { class: "scroll" }, t));
  }
  $("#outlier-box").hidden = rejected.length === 0;
  $("#outlier-list").replaceChildren(...rejected.map((r) =>
    el("div", { class: "flag", text: `${r.id}${r.residual != null ? `: residual ${L(r.residual)} ${u}` : ""}` })));
  // per-pair table: training residuals, or a smoother's leave-one-out ones (the service says which)
  $("#residuals-title").textContent = view.residual_kind === "leave-one-out" ? "Per-pair leave-one-out residuals" : "Per-pair training residuals";
  $("#residuals-kind").textContent = residualKindText(view);
  const worst = Math.max(...view.residuals.map((r) => r.norm));
  $("#results-table tbody").replaceChildren(...view.residuals.map((r) => {
    const tr = el("tr", { "data-id": r.id });
    if (r.outlier) tr.className = "outlier"; else if (r.norm === worst) tr.className = "worst";
    for (const v of [r.id, fmt(r.u, 2), fmt(r.v, 2), L(r.dx), L(r.dy), L(r.dz), L(r.norm)]) tr.append(el("td", { text: v }));
    tr.append(el("td", { text: r.outlier ? "yes" : "" }));
    return tr;
  }));
  $("#results-table thead tr").replaceChildren(...["id", "u (px)", "v (px)", `dx (${u})`, `dy (${u})`, `dz (${u})`,
    `|e| (${u})`, "outlier"].map((h) => el("th", { text: h })));
  drawResiduals(view);
  // the chart is per generation: only the PSO has generations (lsq's history is per evaluation)
  const h = (o.name === "pso" && view.history) || [];
  $("#fitness-box").hidden = h.length === 0;
  if (h.length) drawFitness(h, h.length);
  markStored();
  return view;
}

async function download() {
  if (!state.result) return;
  const id = state.result.id;
  const r = await fetch(`/api/calibrations/${encodeURIComponent(id)}`);
  if (!r.ok) { setStatus($("#run-status"), `download failed: ${r.status}`, "error"); return; }
  const url = URL.createObjectURL(new Blob([await r.text()], { type: "application/json" }));
  const a = el("a", { href: url, download: `eyetohand-${id}.json` });
  document.body.append(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 5000);
}

// ------------------------------------------------------------------ map a point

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
    const r = await api("POST", `/api/calibrations/${encodeURIComponent(state.result.id)}/map`, { points: [p] });
    const q = r.points[0];
    const dec = Math.max(lengthDecimals(state.result), unitDecimals(state.result.units));   // a position: at least 0.1 µm
    $("#map-x").textContent = fmtLen(q.x, dec);
    $("#map-y").textContent = fmtLen(q.y, dec);
    $("#map-zout").textContent = fmtLen(q.z, dec);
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

// ------------------------------------------------------------------ verify on fresh pairs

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
    const v = await api("POST", `/api/calibrations/${encodeURIComponent(state.result.id)}/verify`, body);
    drawVerification(v);
    document.dispatchEvent(new CustomEvent("eyetohand:verified", { detail: { calibration: state.result.id } }));
    setStatus($("#verify-status"), `${v.n} fresh pairs from ${verifyState.pairs.source}`);
  } catch (e) { setStatus($("#verify-status"), e.message, "error"); $("#verify-out").hidden = true; }
  $("#verify-run").disabled = false;
}

function drawVerification(v) {
  const u = v.units, pt = v.pattern || {};
  const L = (x) => fmtLen(x, state.result && state.result.units === u ? state.result : { units: u, metrics: { rms: v.rms } });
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

// ------------------------------------------------------------------ stored calibrations

// The stored calibrations changed (a fit, a delete): the list, and the cells panel (cells.js listens;
// `cell` names the cell that got a new version).
async function refreshStored(cell) {
  document.dispatchEvent(new CustomEvent("eyetohand:stored", { detail: { cell: cell || null } }));
  try {
    const list = await api("GET", "/api/calibrations");
    const tb = $("#stored tbody");
    tb.replaceChildren(...list.map((c) => {
      const open = el("button", { type: "button", class: "secondary small", text: "open" });
      open.addEventListener("click", () => { state.job = null; showCalibration(c.id).catch((e) => setStatus($("#stored-status"), e.message, "error")); });
      const del = el("button", { type: "button", class: "secondary small", text: "delete" });
      // the dialog of actions.js names the cell whose map it changes, and refuses the active version
      del.addEventListener("click", async () => { if (await confirmDelete(c.id, $("#stored-status"))) refreshStored(); });
      const tr = el("tr", { "data-id": c.id }, el("td", { class: "mono", text: c.id }), el("td", { text: (c.created || "").replace("T", " ").replace("+00:00", " UTC") }),
        el("td", { text: c.model || "?" }), el("td", { text: c.optimizer || "" }), el("td", { text: c.n ?? "" }),
        el("td", { text: expectedText(c) }), el("td", {}, open, " ", del));
      return tr;
    }));
    $("#stored-status").textContent = list.length ? "" : "none yet";
    $("#health").textContent = $("#health").textContent.replace(/\d+ stored/, `${list.length} stored`);
    markStored();
  } catch (e) { $("#stored-status").textContent = e.message; }
}

// A stored calibration's one error figure, as the registry gives it: the expected error on new
// points and how it was obtained, else the training rms labelled as such.
function expectedText(c, withUnits = true) {
  const u = withUnits ? ` ${c.units}` : "";
  if (c.expected_rms != null)
    return `${fmtLen(c.expected_rms, { units: c.units, metrics: { rms: c.expected_rms } })}${u} (${c.expected_how})`;
  if (c.rms != null) return `training rms ${fmtLen(c.rms, { units: c.units, metrics: { rms: c.rms } })}${u}, no held-out estimate`;
  return c.error || "";
}

function markStored() {
  for (const tr of document.querySelectorAll("#stored tbody tr"))
    tr.classList.toggle("current", !!state.result && tr.dataset.id === state.result.id);
}

// ------------------------------------------------------------------ paper comparison

// Find the per-check-point errors of each method in the comparison: {method: [e1, e2, ...]}.
function findErrorTable(obj) {
  if (!obj || typeof obj !== "object") return null;
  const isNums = (a) => Array.isArray(a) && a.length > 0 && a.every((x) => typeof x === "number" || x === null);
  const entries = Object.entries(obj).filter(([, v]) => isNums(v));
  if (entries.length >= 2 && entries.every(([, v]) => v.length === entries[0][1].length)) return Object.fromEntries(entries);
  // {method: {errors: [...]}} or a list of {name, errors}
  for (const key of ["errors", "norm", "norms", "error", "check_errors", "e"]) {
    const m = {};
    const items = Array.isArray(obj) ? obj.map((r) => [r.method || r.name || r.label, r]) : Object.entries(obj);
    for (const [name, v] of items) if (v && typeof v === "object" && isNums(v[key])) m[name] = v[key];
    if (Object.keys(m).length >= 2) return m;
  }
  for (const v of Object.values(obj)) {
    if (v && typeof v === "object") { const t = findErrorTable(v); if (t) return t; }
  }
  return null;
}

async function runCompare() {
  setStatus($("#compare-status"), "running the paper's methods on the check points…");
  $("#compare-run").disabled = true;
  try {
    const res = await api("GET", `/api/paper/compare?seed=${parseInt($("#seed").value || "0", 10)}&preset=${encodeURIComponent($("#preset").value || "paper")}`);
    drawCompare(res);
    setStatus($("#compare-status"), "");
  } catch (e) { setStatus($("#compare-status"), e.message, "error"); }
  $("#compare-run").disabled = false;
}

function compareTable(res) {
  // eyetohand.analysis.paper: {check: {ids}, methods: [{key, label, source, norm: [...], summary}], units}
  if (Array.isArray(res.methods) && res.methods.length && res.methods.every((m) => Array.isArray(m.norm))) {
    return { ids: (res.check && res.check.ids) || res.methods[0].norm.map((_, i) => String(i + 1)),
             methods: res.methods.map((m) => ({ key: m.key, label: m.label || m.key, source: m.source, norm: m.norm, summary: m.summary })) };
  }
  const t = findErrorTable(res);   // any other shape: {method: [errors]} somewhere in it
  if (!t) return null;
  const names = Object.keys(t);
  return { ids: res.check_ids || t[names[0]].map((_, i) => String(i + 1)),
           methods: names.map((k) => ({ key: k, label: k, source: "", norm: t[k], summary: null })) };
}

function drawCompare(res) {
  const out = $("#compare-out");
  const cmp = compareTable(res);
  if (!cmp) { out.replaceChildren(el("pre", { text: JSON.stringify(res, null, 2) })); return; }
  const u = res.units || "mm", ids = cmp.ids.map(String), methods = cmp.methods, n = ids.length;
  const rms = (a) => Math.sqrt(a.reduce((s, x) => s + x * x, 0) / a.length);
  // summary: one row per method
  const sumRows = methods.map((m) => ({ method: m.label, source: m.source,
    rms: m.summary ? m.summary.rms : rms(m.norm), mean: m.summary ? m.summary.mean : m.norm.reduce((a, b) => a + b, 0) / m.norm.length,
    max: m.summary ? m.summary.max : Math.max(...m.norm) }));
  const fl = (x) => fmtLen(x, { units: u, metrics: { rms: Math.min(...sumRows.map((r) => r.rms).filter((x) => x > 0)) } });
  const summary = tableFrom(sumRows, [{ key: "method" }, { key: "source" }, { key: "rms", label: `rms (${u})`, format: fl },
                                      { key: "mean", label: `mean (${u})`, format: fl }, { key: "max", label: `max (${u})`, format: fl }]);
  summary.id = "compare-summary";
  // per check point
  const rows = ids.map((id, i) => Object.fromEntries([["point", id], ...methods.map((m, j) => [`m${j}`, m.norm[i]])]));
  const t = tableFrom(rows, [{ key: "point", label: "check point" }, ...methods.map((m, j) => ({ key: `m${j}`, label: m.label, format: fl }))]);
  t.id = "compare-table";
  // grouped bar chart of the 2-norm error, Fig. 5 style
  const W = 760, T = 14, R = 10, L = 56, B = 40 + 18 * methods.length, H = 230 + B;   // one legend line per method
  const s = svg("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": "2-norm error per check point and method", id: "compare-svg" });
  const all = methods.flatMap((m) => m.norm.filter((x) => x != null));
  const ymax = Math.max(...all, 1e-12) * 1.1;
  axes(s, W, H, L, R, T, B);
  const Y = (v) => T + (H - T - B) * (1 - v / ymax);
  const yts = niceTicks(0, ymax);
  for (const tk of yts) {
    s.append(svg("line", { x1: L, x2: W - R, y1: Y(tk), y2: Y(tk), stroke: "#e6e9ee" }));
    s.append(text(L - 6, Y(tk) + 4, tickLabel(tk, yts.step), "end"));
  }
  const colors = ["#1f6feb", "#2e7d32", "#f0a030", "#8e24aa", "#9aa5b1", "#c62828", "#00838f"];
  const gw = (W - L - R) / n, bw = gw * 0.84 / methods.length;
  for (let i = 0; i < n; i++) {
    methods.forEach((m, j) => {
      const v = m.norm[i];
      if (v == null) return;
      const r = svg("rect", { x: L + gw * i + gw * 0.08 + bw * j, y: Y(v), width: Math.max(bw - 1, 1), height: Y(0) - Y(v),
                              fill: colors[j % colors.length], "fill-opacity": m.source === "printed" ? 0.45 : 1 });
      const tt = svg("title"); tt.textContent = `${m.label}, point ${ids[i]}: ${fmt(v)} ${u}`; r.append(tt);
      s.append(r);
    });
    s.append(text(L + gw * (i + 0.5), H - B + 14, ids[i], "middle"));
  }
  methods.forEach((m, j) => {
    const x = L, y = H - B + 34 + 18 * j;
    s.append(svg("rect", { x, y: y - 10, width: 12, height: 12, fill: colors[j % colors.length], "fill-opacity": m.source === "printed" ? 0.45 : 1 }));
    s.append(text(x + 16, y, m.label, "start", undefined, 13));
  });
  s.append(text(14, T + (H - T - B) / 2, `2-norm error (${u})`, "middle", `rotate(-90 14 ${T + (H - T - B) / 2})`));
  out.replaceChildren(el("div", { class: "plot" }, s), el("h3", { text: "Summary over the check points" }), el("div", { class: "scroll" }, summary),
    el("h3", { text: `2-norm error per check point (${u})` }), el("div", { class: "scroll" }, t),
    el("p", { class: "muted small", text: "Computed: fitted here on Table 1. Printed (pale bars): the paper's own predictions, compared with the same actual coordinates." }));
}

// ------------------------------------------------------------------ wiring

document.addEventListener("DOMContentLoaded", () => {
  $("#load-paper").addEventListener("click", loadPaper);
  $("#csv-file").addEventListener("change", uploadCsv);
  $("#toggle-paste").addEventListener("click", () => { $("#paste-box").hidden = !$("#paste-box").hidden; });
  $("#parse-paste").addEventListener("click", () => parseText($("#paste-text").value, "pasted.csv"));
  $("#detect-box").addEventListener("submit", detectImages);
  $("#units").addEventListener("change", () => { if (state.pairs) usePairs({ ...state.pairs, units: $("#units").value }); });
  $("#model").addEventListener("change", onModel);
  $("#optimizer").addEventListener("change", onOptimizer);
  for (const id of INPUTS) for (const ev of ["change", "input"]) $(`#${id}`).addEventListener(ev, saveInputs);
  $("#run").addEventListener("click", run);
  $("#cancel").addEventListener("click", cancelJob);
  $("#download").addEventListener("click", download);
  $("#map-form").addEventListener("submit", mapPoint);
  $("#compare-run").addEventListener("click", runCompare);
  $("#verify-file").addEventListener("change", verifyUpload);
  $("#verify-toggle-paste").addEventListener("click", () => { $("#verify-paste-box").hidden = !$("#verify-paste-box").hidden; });
  $("#verify-run").addEventListener("click", runVerify);
  init();
});
