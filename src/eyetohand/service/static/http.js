// eyetohand page: talking to the service's JSON API.

// Who makes a change, for the registry's audit log (X-Eyetohand-User; set in the cells panel):
// without it the service logs the client's address.
const ACTOR_KEY = "eyetohand.page.actor";

export function actorName() {
  try { return localStorage.getItem(ACTOR_KEY) || ""; } catch (e) { return ""; }
}

export function setActorName(name) {
  try { if (name) localStorage.setItem(ACTOR_KEY, name); else localStorage.removeItem(ACTOR_KEY); } catch (e) { /* storage off */ }
}

// The headers of a change: the actor's name when there is one.
export function actorHeaders(headers = {}) {
  return actorName() ? { ...headers, "x-eyetohand-user": actorName() } : headers;
}

// The service's message of a failed response (its `detail`, else the status).
export function errorText(r, data) {
  const msg = data && data.detail ? data.detail : `${r.status} ${r.statusText}`;
  return typeof msg === "string" ? msg : JSON.stringify(msg);
}

// A JSON request; the parsed answer, or an Error with the service's message and the status.
export async function api(method, path, body) {
  const opts = { method, headers: method !== "GET" ? actorHeaders() : {} };
  if (body !== undefined) {
    opts.headers["content-type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  const r = await fetch(path, opts);
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (e) { data = { detail: text }; }
  if (!r.ok) {
    const err = new Error(errorText(r, data));
    err.status = r.status;
    throw err;
  }
  return data;
}

export const calibrationPath = (id, rest = "") => `/api/calibrations/${encodeURIComponent(id)}${rest}`;
export const cellPath = (name, rest = "") => `/api/cells/${encodeURIComponent(name)}${rest}`;
