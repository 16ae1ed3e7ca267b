// eyetohand page, the cells panel: the registry's cells, their calibration versions (activate,
// upload a calibration file, compare two versions' maps), each cell's verification history
// (history.js) and its audit log.  Every number shown is the service's.

import { $, el, setStatus } from "./dom.js";
import { actorHeaders, actorName, api, calibrationPath, cellPath, setActorName } from "./http.js";
import { fmt, lengthText, when } from "./format.js";
import { setCellAddress, state } from "./state.js";
import { showCalibration } from "./result.js";
import { expectedText, refreshStored } from "./stored.js";
import { confirmActivate } from "./actions.js";
import { drawHistory } from "./history.js";

const cells = {
  list: [],             // GET /api/cells
  name: null,           // the cell shown
  detail: null,         // GET /api/cells/{name}
};

const CELL_KEY = "eyetohand.page.cell";     // the Cell menu of step 2, kept across a reload

// ------------------------------------------------------------------ the list of cells

async function refreshCells(focusCell) {
  try {
    cells.list = await api("GET", "/api/cells");
  } catch (e) { setStatus($("#cells-status"), e.message, "error"); return; }
  const tb = $("#cells-table tbody");
  tb.replaceChildren(...cells.list.map((c) => {
    const open = el("button", { type: "button", class: "secondary small", text: "open", "aria-label": `open cell ${c.name}` });
    open.addEventListener("click", () => selectCell(c.name));
    const actions = el("td", {}, open);
    if (c.versions === 0) {             // the service deletes empty cells only
      const del = el("button", { type: "button", class: "secondary small delete-cell", text: "delete", "aria-label": `delete cell ${c.name}` });
      del.addEventListener("click", () => deleteCell(c.name));
      actions.append(" ", del);
    }
    return el("tr", { "data-name": c.name }, el("td", { class: "mono", text: c.name }),
      el("td", { class: "mono", text: c.active_id || "none" }), el("td", { text: String(c.versions) }),
      el("td", { class: "desc", text: c.description || "" }), actions);
  }));
  setStatus($("#cells-status"), cells.list.length ? "" : "no cells yet: create one below");
  fillCellMenu();
  const q = new URLSearchParams(window.location.search).get("cell");
  const want = focusCell || cells.name || q;
  if (want && cells.list.some((c) => c.name === want)) await selectCell(want);
  else if (cells.name) { cells.name = null; $("#cell-detail").hidden = true; setCellAddress(null); }
  markCells();
}

function markCells() {
  for (const tr of document.querySelectorAll("#cells-table tbody tr"))
    tr.classList.toggle("current", tr.dataset.name === cells.name);
}

// step 2's Cell menu: none, or a cell whose new version the result becomes
function fillCellMenu() {
  const sel = $("#cell");
  const keep = sel.value || localStorage.getItem(CELL_KEY) || "";
  sel.replaceChildren(el("option", { value: "", text: "none" }),
    ...cells.list.map((c) => el("option", { value: c.name, text: c.name })));
  sel.value = cells.list.some((c) => c.name === keep) ? keep : "";
}

async function createCell(ev) {
  ev.preventDefault();
  const name = $("#cell-name").value.trim();
  const status = $("#cell-create-status");
  try {
    await api("POST", "/api/cells", { name, description: $("#cell-description").value.trim() });
    setStatus(status, `cell ${name} created`, "ok");
    $("#cell-name").value = ""; $("#cell-description").value = "";
    await refreshCells(name);
  } catch (e) { setStatus(status, e.message, "error"); }
}

async function deleteCell(name) {
  if (!confirm(`Delete the empty cell ${name}?`)) return;
  try {
    await api("DELETE", cellPath(name));
    setStatus($("#cells-status"), `cell ${name} deleted`);
  } catch (e) { setStatus($("#cells-status"), e.message, "error"); }
  await refreshCells();
}

// ------------------------------------------------------------------ one cell

async function selectCell(name) {
  let d;
  try { d = await api("GET", cellPath(name)); }
  catch (e) { setStatus($("#cells-status"), `cell ${name}: ${e.message}`, "error"); return; }
  const other = cells.name !== name;
  cells.name = name; cells.detail = d;
  setCellAddress(name);
  $("#cell-detail").hidden = false;
  $("#cell-title").textContent = name;
  $("#cell-about").textContent = `${d.description ? d.description + ". " : ""}Created ${when(d.created)}; ` +
    `${d.versions.length} version${d.versions.length === 1 ? "" : "s"}, active: ${d.active_id || "none"}.`;
  $("#cell-no-active").textContent = d.no_active || "";
  $("#cell-no-active").hidden = !d.no_active;
  drawVersions(d);
  fillCompare(d, other);
  if (other) { $("#cmp-out").hidden = true; setStatus($("#cmp-status"), ""); setStatus($("#cell-status"), ""); }
  markCells();
  await Promise.all([drawHistory(name, () => cells.name === name), drawAudit(name)]);
}

const VERSION_COLUMNS = ["v", "id", "created (UTC)", "created by", "model (optimizer)", "units", "n",
                         "expected error on new points", "training rms", "active", ""];

function drawVersions(d) {
  $("#versions-table thead tr").replaceChildren(...VERSION_COLUMNS.map((h) => el("th", { text: h })));
  $("#versions-table tbody").replaceChildren(...d.versions.map((v) => {
    const tr = el("tr", { "data-id": v.id, class: v.active ? "current" : "" });
    const T = (x) => (x == null ? "–" : lengthText(x, v.units, v.rms));
    const by = `${v.created_by}${v.source && v.source !== "fit" ? ` (${v.source})` : ""}`;
    const expected = v.expected_rms != null ? expectedText(v, false) : "no held-out estimate";
    for (const x of [v.version ?? "", v.id, when(v.created), by, `${v.model || "?"}${v.optimizer ? ` (${v.optimizer})` : ""}`,
                     v.units || "", v.n ?? "", expected, T(v.rms)]) tr.append(el("td", { text: String(x) }));
    tr.cells[1].className = "mono";
    const act = el("td", { class: "active-cell" });
    if (v.active) act.append(el("span", { class: "active-mark", text: "● active" }));
    else {
      const b = el("button", { type: "button", class: "small activate", text: "Activate", "aria-label": `activate ${v.id}` });
      b.addEventListener("click", () => activate(v.id));
      act.append(b);
    }
    const open = el("button", { type: "button", class: "secondary small", text: "open", "aria-label": `open ${v.id}` });
    open.addEventListener("click", () => {
      state.job = null;
      showCalibration(v.id).then(() => $("#results-card").scrollIntoView()).catch((e) => setStatus($("#cell-status"), e.message, "error"));
    });
    tr.append(act, el("td", {}, open));
    return tr;
  }));
}

// the dialog of actions.js shows what changes for the robot first
async function activate(cid) {
  if (await confirmActivate(cells.name, cid, $("#cell-status"))) await refreshCells(cells.name);
}

// a calibration file into the cell, sent as it is: the service validates it as Calibration.load does
async function uploadCalibration(ev) {
  const f = ev.target.files[0];
  ev.target.value = "";
  if (!f || !cells.name) return;
  const status = $("#cell-status");
  setStatus(status, `uploading ${f.name}…`);
  // sent as a new version; "make it the active version" then asks as Activate does (actions.js),
  // except that a cell with no active version takes it at once
  const name = cells.name, activateIt = $("#cell-upload-activate").checked;
  const q = "?" + new URLSearchParams({ filename: f.name.replace(/[\/\\\x00-\x1f]/g, "_").slice(0, 255) });
  try {
    const headers = actorHeaders({ "content-type": "application/json" });
    const r = await fetch(cellPath(cells.name, `/calibrations${q}`), { method: "POST", headers, body: await f.text() });
    const data = await r.json().catch(() => ({}));
    if (!r.ok) throw new Error(typeof data.detail === "string" ? data.detail : `${r.status} ${r.statusText}`);
    setStatus(status, `${f.name} added to ${name} as ${data.id}`, "ok");
    await refreshCells(name);
    refreshStored(null, false);       // the Stored calibrations list, without telling this panel again
    if (activateIt && cells.detail && cells.detail.active_id !== data.id) {
      if (await confirmActivate(name, data.id, status)) await refreshCells(name);
      else setStatus(status, `${f.name} added to ${name} as ${data.id}, not activated`);
    }
  } catch (e) { setStatus(status, `${f.name} was not added: ${e.message}`, "error"); }
}

// ------------------------------------------------------------------ compare two versions

function fillCompare(d, reset) {
  const opts = () => d.versions.map((v) => el("option", { value: v.id,
    text: `v${v.version ?? "?"} ${v.id}${v.active ? " (active)" : ""}` }));
  const [a, b] = [$("#cmp-a"), $("#cmp-b")];
  const keep = reset ? [null, null] : [a.value, b.value];
  a.replaceChildren(...opts()); b.replaceChildren(...opts());
  const ids = d.versions.map((v) => v.id);
  // default: the newest version (B) against the one before it (A)
  a.value = ids.includes(keep[0]) ? keep[0] : (ids[1] || ids[0] || "");
  b.value = ids.includes(keep[1]) ? keep[1] : (ids[0] || "");
  $("#cmp-run").disabled = ids.length === 0;
}

async function compareVersions(ev) {
  ev.preventDefault();
  const a = $("#cmp-a").value, b = $("#cmp-b").value;
  if (!a || !b) return;
  setStatus($("#cmp-status"), "comparing…");
  try {
    const r = await api("GET", cellPath(cells.name, `/compare?a=${encodeURIComponent(a)}&b=${encodeURIComponent(b)}`));
    // the box reaches past the calibrated areas (each version's convex hull): say when the largest
    // difference is where the maps extrapolate (the service compares inside both areas only) (the inside flag of each version's own map)
    const [ia, ib] = await Promise.all([a, b].map((id) => api("POST", calibrationPath(id, "/map"),
      { points: [{ u: r.at_pixel[0], v: r.at_pixel[1] }] }).then((m) => m.points[0].inside, () => null)));
    const where = ia === false && ib === false ? "outside both versions' calibrated areas: the maps extrapolate there"
      : ia === false || ib === false ? `outside the calibrated area of ${ia === false ? "A" : "B"}: it extrapolates there`
      : ia && ib ? "inside both calibrated areas" : "";
    const u = r.units, L = (x) => `${lengthText(x, u, r.max_difference || r.rms_difference)} ${u}`;
    $("#cmp-max").textContent = L(r.max_difference);
    $("#cmp-max").dataset.value = r.max_difference;
    $("#cmp-at").textContent = `(${fmt(r.at_pixel[0], 1)}, ${fmt(r.at_pixel[1], 1)}) px`;
    $("#cmp-at").dataset.value = JSON.stringify(r.at_pixel);
    $("#cmp-rms").textContent = L(r.rms_difference);
    $("#cmp-rms").dataset.value = r.rms_difference;
    const [u0, v0, u1, v1] = r.area;
    $("#cmp-area").textContent = `${r.points} pixels of the area both versions were calibrated on ` +
      `(u ${fmt(u0, 1)} to ${fmt(u1, 1)} px, v ${fmt(v0, 1)} to ${fmt(v1, 1)} px; a ${r.grid} × ${r.grid} grid, ` +
      `the calibration pixels and the area's corners)`;
    $("#cmp-where").textContent = where ? `(${where})` : "";
    $("#cmp-where").classList.toggle("flag", /outside/.test(where));
    $("#cmp-out").hidden = false;
    setStatus($("#cmp-status"), a === b ? "A and B are the same version" : `B ${b} minus A ${a}`);
  } catch (e) { $("#cmp-out").hidden = true; setStatus($("#cmp-status"), e.message, "error"); }
}

// ------------------------------------------------------------------ audit log

async function drawAudit(name) {
  let rows;
  try { rows = await api("GET", `/api/audit?cell=${encodeURIComponent(name)}&limit=50`); }
  catch (e) { $("#audit-table tbody").replaceChildren(); return; }
  if (name !== cells.name) return;
  const detail = (d) => Object.entries(d || {}).filter(([, v]) => v !== "")
    .map(([k, v]) => `${k} ${v === null ? "none" : typeof v === "number" ? fmt(v) : typeof v === "object" ? JSON.stringify(v) : v}`).join(", ");
  $("#audit-table tbody").replaceChildren(...rows.map((a) => el("tr", { "data-id": a.id, "data-action": a.action },
    el("td", { text: when(a.at) }), el("td", { text: a.actor }), el("td", { text: a.action }),
    el("td", { class: "mono", text: a.calibration_id || "" }), el("td", { class: "desc", text: detail(a.detail) }))));
}

// ------------------------------------------------------------------ who makes the changes

// the service takes a printable name of at most 100 characters; a header carries Latin-1 only
function setActor() {
  const name = $("#actor").value.trim();
  if (name && !/^[\x20-\x7e\u00a0-\u00ff]{1,100}$/.test(name)) {
    setStatus($("#actor-status"), "your name: at most 100 printable Latin-1 characters (a header carries no others); " +
      "changes are logged with this computer's address until it is fixed", "error");
    setActorName("");
    return;
  }
  setActorName(name);
  setStatus($("#actor-status"), name ? `changes are logged as ${name}` : "");
}

export function wireCells() {
  // the stored calibrations changed (a fit, a delete; at start-up too)
  document.addEventListener("eyetohand:stored", (ev) => refreshCells(ev.detail && ev.detail.cell));
  // a verification run in step 5 adds to a cell's history
  document.addEventListener("eyetohand:verified", () => { if (cells.name) selectCell(cells.name); });
  $("#actor").value = actorName();
  $("#actor").addEventListener("input", setActor);
  $("#cell-create-form").addEventListener("submit", createCell);
  $("#cell-upload").addEventListener("change", uploadCalibration);
  $("#cmp-form").addEventListener("submit", compareVersions);
  $("#cell").addEventListener("change", () => {
    try { localStorage.setItem(CELL_KEY, $("#cell").value); } catch (e) { /* storage off */ }
  });
}
