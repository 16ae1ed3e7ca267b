// eyetohand page: building and updating the document (no libraries).

import { fmt } from "./format.js";

export const $ = (sel) => document.querySelector(sel);

// An element with attributes (`class`, `text` or any attribute) and children (null and undefined skipped).
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v; else if (k === "text") e.textContent = v; else e.setAttribute(k, v);
  }
  for (const c of children) if (c !== null && c !== undefined) e.append(c);
  return e;
}

// A status line: its text and its kind (error, ok or neither).
export function setStatus(node, text, kind) {
  node.textContent = text || "";
  node.classList.remove("error", "ok");
  if (kind) node.classList.add(kind);
}

// A select's options from [value, label] items; `preferred` chosen when it is one of them.
export function fillSelect(sel, items, preferred) {
  sel.replaceChildren(...items.map(([v, label]) => el("option", { value: v, text: label })));
  if (items.some(([v]) => v === preferred)) sel.value = preferred;
}

// A data table: one row per record, columns {key, label?, format?(value, row)} (without a format:
// numbers by fmt, anything else as it is).
export function tableFrom(rows, columns, { rowClass } = {}) {
  const head = el("tr", {}, ...columns.map((c) => el("th", { text: c.label || c.key })));
  const body = el("tbody", {}, ...rows.map((r) => {
    const tr = el("tr");
    if (rowClass) { const c = rowClass(r); if (c) tr.className = c; }
    for (const c of columns) {
      const v = r[c.key];
      tr.append(el("td", { text: c.format ? c.format(v, r) : (typeof v === "number" ? fmt(v) : (v ?? "")) }));
    }
    return tr;
  }));
  return el("table", { class: "data" }, el("thead", {}, head), body);
}

// Save `blob` as the file `name` (the browser's download).
export function saveBlob(blob, name) {
  const url = URL.createObjectURL(blob);
  const a = el("a", { href: url, download: name });
  document.body.append(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 5000);
}
