// eyetohand page: the pieces of its SVG plots (axes box, ticks, labels).

const SVGNS = "http://www.w3.org/2000/svg";

export function svg(tag, attrs = {}) {
  const e = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  return e;
}

// About n round ticks (1, 2 or 5 times a power of ten) covering lo..hi; the array's `step` is their spacing.
export function niceTicks(lo, hi, n = 5) {
  const span = hi - lo || Math.abs(hi) || 1;
  const step0 = span / n;
  const mag = Math.pow(10, Math.floor(Math.log10(step0)));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => span / s <= n) || 10 * mag;
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + step * 1e-9; t += step) out.push(+t.toPrecision(12));
  out.step = step;
  return out;
}

export function tickLabel(t, step) {
  // enough decimals to tell neighbouring ticks apart
  const d = Math.max(0, Math.min(12, -Math.floor(Math.log10(step) + 1e-9)));
  const a = Math.abs(t);
  return a !== 0 && (a >= 1e6 || a < 1e-4) ? t.toExponential(2) : t.toFixed(d);
}

// The plot's box, inside margins L, R, T, B of a W x H drawing.
export function axes(s, W, H, L, R, T, B) {
  s.append(svg("rect", { x: L, y: T, width: W - L - R, height: H - T - B, fill: "#fff", stroke: "#c3cad3" }));
}

export function text(x, y, str, anchor = "start", transform, size = 11) {
  const t = svg("text", { x, y, "font-size": size, fill: "#5f6b7a", "text-anchor": anchor });
  if (transform) t.setAttribute("transform", transform);
  t.textContent = str;
  return t;
}
