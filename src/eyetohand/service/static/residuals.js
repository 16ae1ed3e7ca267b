// eyetohand page, step 3: the residual plot, the calibration pixels in image coordinates (u right,
// v down) with their convex hull and each pair's residual as an arrow.

import { $ } from "./dom.js";
import { fmtLen } from "./format.js";
import { niceTicks, svg, text } from "./plot.js";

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

// The drawing's frame: the pixels' box grown by 8 % of its span, fitted into a W x H drawing with margin M.
function imageFrame(rows, W, H, M) {
  let umin = Math.min(...rows.map((r) => r.u)), umax = Math.max(...rows.map((r) => r.u));
  let vmin = Math.min(...rows.map((r) => r.v)), vmax = Math.max(...rows.map((r) => r.v));
  const span = Math.max(umax - umin, vmax - vmin, 1);
  umin -= 0.08 * span; umax += 0.08 * span; vmin -= 0.08 * span; vmax += 0.08 * span;
  const k = Math.min((W - 2 * M) / (umax - umin), (H - 2 * M) / (vmax - vmin));
  const ox = M + ((W - 2 * M) - k * (umax - umin)) / 2, oy = M + ((H - 2 * M) - k * (vmax - vmin)) / 2;
  const X = (u) => ox + k * (u - umin), Y = (v) => oy + k * (v - vmin);   // v down, as in the image
  return { umin, umax, vmin, vmax, k, X, Y };
}

function drawFrame(s, { umin, umax, vmin, vmax, k, X, Y }) {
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
}

// One pair: its dot, its id and its arrow (an outlier's a fixed-length direction).
function pairMark(r, view, { X, Y }, scale, arrowPx) {
  const x = X(r.u), y = Y(r.v);
  const g = svg("g", { class: r.outlier ? "pt outlier" : "pt" });
  const title = svg("title"); title.textContent = `${r.id}: |e| = ${fmtLen(r.norm, view)} ${view.units}${r.outlier ? " (outlier, direction only)" : ""}`;
  g.append(title);
  const d = Math.hypot(r.du, r.dv);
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
  return g;
}

export function drawResiduals(view) {
  const rows = view.residuals;
  const W = 640, H = 480, M = 44;
  const frame = imageFrame(rows, W, H, M);
  const s = svg("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": "residual vectors over the image", id: "residual-svg" });
  drawFrame(s, frame);
  const { X, Y, k } = frame;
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
  for (const r of rows) s.append(pairMark(r, view, frame, scale, arrowPx));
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
