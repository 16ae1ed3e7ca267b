// A readable API reference drawn from the service's own OpenAPI schema (/openapi.json), with no
// third-party code: FastAPI's /docs and /redoc load theirs from a CDN into this origin.

import { $, el } from "./dom.js";

const refName = (ref) => ref.split("/").pop();
const anchor = (name) => `schema-${name}`;

// A schema as a short type expression, with links to the named schemas.
function typeOf(s) {
  if (!s) return document.createTextNode("any");
  if (s.$ref) return el("a", { href: `#${anchor(refName(s.$ref))}`, text: refName(s.$ref) });
  const alts = s.anyOf || s.oneOf;
  if (alts) {
    const span = el("span");
    alts.forEach((a, i) => { if (i) span.append(" | "); span.append(typeOf(a)); });
    return span;
  }
  if (s.type === "array") { const span = el("span", {}, "list of "); span.append(typeOf(s.items)); return span; }
  if (s.type === "object" && s.additionalProperties && typeof s.additionalProperties === "object") {
    const span = el("span", {}, "object of "); span.append(typeOf(s.additionalProperties)); return span;
  }
  let t = s.type || (s.enum ? "enum" : "any");
  if (s.enum) t += ` (${s.enum.map((v) => JSON.stringify(v)).join(", ")})`;
  return document.createTextNode(t);
}

function limits(s) {
  if (!s) return "";
  const out = [];
  for (const [k, w] of [["minimum", "≥"], ["exclusiveMinimum", ">"], ["maximum", "≤"], ["exclusiveMaximum", "<"],
                        ["minLength", "length ≥"], ["maxLength", "length ≤"], ["minItems", "items ≥"], ["maxItems", "items ≤"]])
    if (s[k] !== undefined) out.push(`${w} ${s[k]}`);
  if (s.default !== undefined) out.push(`default ${JSON.stringify(s.default)}`);
  return out.join(", ");
}

function fieldTable(rows) {
  const t = el("table", { class: "data api-fields" });
  t.append(el("thead", {}, el("tr", {}, ...["name", "in", "type", "required", "limits", "description"].map((h) => el("th", { text: h })))));
  const tb = el("tbody");
  for (const r of rows)
    tb.append(el("tr", {}, el("td", { class: "mono", text: r.name }), el("td", { text: r.where }),
      el("td", {}, typeOf(r.schema)), el("td", { text: r.required ? "yes" : "" }), el("td", { text: limits(r.schema) }),
      el("td", { class: "desc", text: r.description || (r.schema && r.schema.description) || "" })));
  t.append(tb);
  return el("div", { class: "scroll" }, t);
}

function operation(path, method, op) {
  const id = op.operationId || `${method}-${path}`;
  const card = el("section", { class: "card api-op", id, "data-method": method.toUpperCase(), "data-path": path });
  card.append(el("h2", {}, el("span", { class: `verb verb-${method}`, text: method.toUpperCase() }),
                 el("code", { text: path })));
  if (op.summary) card.append(el("p", { class: "muted", text: op.summary }));
  if (op.description) card.append(el("p", { class: "api-desc", text: op.description }));
  const params = (op.parameters || []).map((p) => ({ name: p.name, where: p.in, schema: p.schema, required: p.required, description: p.description }));
  if (params.length) { card.append(el("h3", { text: "Parameters" }), fieldTable(params)); }
  const body = op.requestBody && op.requestBody.content;
  if (body) {
    for (const [type, c] of Object.entries(body)) {
      const p = el("p", {}, `Body (${type}): `);
      p.append(typeOf(c.schema));
      card.append(el("h3", { text: "Request body" }), p);
    }
  }
  const rt = el("table", { class: "data" });
  rt.append(el("thead", {}, el("tr", {}, el("th", { text: "status" }), el("th", { text: "description" }), el("th", { text: "body" }))));
  const rb = el("tbody");
  for (const [code, r] of Object.entries(op.responses || {})) {
    const td = el("td");
    for (const [type, c] of Object.entries(r.content || {})) { td.append(`${type} `); if (c.schema) td.append(typeOf(c.schema)); }
    rb.append(el("tr", {}, el("td", { text: code }), el("td", { class: "desc", text: r.description || "" }), td));
  }
  rt.append(rb);
  card.append(el("h3", { text: "Responses" }), el("div", { class: "scroll" }, rt));
  return card;
}

function schemaBlock(name, s) {
  const box = el("div", { id: anchor(name), class: "api-schema" }, el("h3", { text: name }));
  if (s.description) box.append(el("p", { class: "muted", text: s.description }));
  const req = new Set(s.required || []);
  const props = Object.entries(s.properties || {}).map(([k, v]) => ({ name: k, where: "", schema: v, required: req.has(k), description: v.description }));
  if (props.length) box.append(fieldTable(props));
  else { const p = el("p", {}, "type: "); p.append(typeOf(s)); box.append(p); }
  return box;
}

async function main() {
  let spec;
  try {
    const r = await fetch("/openapi.json");
    if (!r.ok) throw new Error(`${r.status} ${r.statusText}`);
    spec = await r.json();
  } catch (e) {
    const st = $("#api-status"); st.textContent = `cannot read /openapi.json: ${e.message}`; st.className = "status error"; return;
  }
  const info = spec.info || {};
  $("#api-title").textContent = `${info.title || "API"} ${info.version || ""}`.trim();
  $("#api-summary").textContent = info.summary || "";
  $("#api-description").textContent = info.description || "";
  const toc = el("ul", { class: "api-toc" }), ops = [];
  const byTag = new Map();
  for (const [path, item] of Object.entries(spec.paths || {}))
    for (const [method, op] of Object.entries(item)) {
      if (!["get", "post", "put", "patch", "delete"].includes(method)) continue;
      const tag = (op.tags && op.tags[0]) || "other";
      if (!byTag.has(tag)) byTag.set(tag, []);
      byTag.get(tag).push([path, method, op]);
    }
  for (const [tag, list] of byTag) {
    const sub = el("ul");
    for (const [path, method, op] of list) {
      const card = operation(path, method, op);
      ops.push(card);
      sub.append(el("li", {}, el("a", { href: `#${card.id}`, text: `${method.toUpperCase()} ${path}` })));
    }
    toc.append(el("li", {}, el("strong", { text: tag }), sub));
  }
  $("#api-toc").replaceChildren(toc);
  $("#api-ops").replaceChildren(...ops);
  const schemas = (spec.components && spec.components.schemas) || {};
  $("#api-schemas").replaceChildren(...Object.entries(schemas).map(([n, s]) => schemaBlock(n, s)));
  if (location.hash) { const t = document.getElementById(location.hash.slice(1)); if (t) t.scrollIntoView(); }
}

main();
