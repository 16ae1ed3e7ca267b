// eyetohand page: what the optimizer did, as a sentence (from the calibration's optimizer record)
// and, for the PSO, as its best fitness (eq. 16) per generation.

import { $ } from "./dom.js";
import { fmt } from "./format.js";
import { axes, niceTicks, svg, text, tickLabel } from "./plot.js";

// The status of eyetohand's OptimizeResult: lsq 4 = the linear fit is already the least-squares minimum.
export function optimizerSummary(o, history) {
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

// The fitness axis: linear, or logarithmic when the values span more than a factor 20.
function fitnessScale(history) {
  const vals = history.filter((v) => v > 0);
  const lo = vals.length ? Math.min(...vals) : 0.1, hi = vals.length ? Math.max(...vals) : 1;
  const logy = vals.length > 1 && hi / lo > 20;
  const f = logy ? Math.log10 : (v) => v;
  let ylo = f(lo), yhi = f(hi);
  if (yhi - ylo < 1e-12 * Math.max(1, Math.abs(yhi))) { const d = Math.abs(yhi) * 1e-6 || 0.05; ylo -= d; yhi += d; }
  const pad = (yhi - ylo) * 0.08; ylo -= pad; yhi += pad;
  const ticks = logy ? niceTicks(Math.ceil(ylo), Math.floor(yhi)).filter(Number.isInteger).map((e) => Math.pow(10, e))
                     : niceTicks(ylo, yhi, 4);
  const labels = ticks.map((t) => (logy ? t.toExponential(0) : tickLabel(t, ticks.step)));
  return { lo, logy, f, ylo, yhi, ticks, labels };
}

export function drawFitness(history, nGen) {
  const W = 1000, H = 264, R = 16, T = 26, B = 44;
  const n = Math.max(nGen || 0, history.length, 1);
  const { lo, logy, f, ylo, yhi, ticks, labels } = fitnessScale(history);
  const L = 18 + 8.5 * Math.max(4, ...labels.map((x) => x.length));   // ~8 units per 13-unit digit
  const s = svg("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": "fitness per generation" });
  const X = (g) => L + (W - L - R) * (g / n), Y = (v) => T + (H - T - B) * (1 - (f(v) - ylo) / (yhi - ylo));
  axes(s, W, H, L, R, T, B);
  for (const t of niceTicks(0, n)) {
    s.append(svg("line", { x1: X(t), x2: X(t), y1: H - B, y2: H - B + 4, stroke: "#5f6b7a" }));
    const nearEnd = X(t) + 4.5 * String(t).length > W - 2;      // keep the last label inside the plot
    s.append(text(nearEnd ? W - 2 : X(t), H - B + 17, String(t), nearEnd ? "end" : "middle", undefined, 13));
  }
  ticks.forEach((t, i) => {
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
