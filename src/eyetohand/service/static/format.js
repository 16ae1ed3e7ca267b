// eyetohand page: numbers as text.  Lengths follow the rule of eyetohand.core.formatting, which the
// service sends as `length_format` in GET /api/features (eyetohand.service.lengths): the page has
// no rule of its own, and prints a length with the digits the command line prints for it
// (tests/test_browser.py compares the two on a grid of values in every unit).

// A number that is not a length: integers as they are, tiny or huge ones in exponent form.
export function fmt(x, digits = 4) {
  if (x === null || x === undefined || Number.isNaN(x)) return "–";
  if (typeof x !== "number") return String(x);
  if (Number.isInteger(x) && Math.abs(x) < 1e9) return String(x);
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return x.toExponential(digits - 1);
  return x.toFixed(digits);
}

// An ISO time of the service (UTC) as "YYYY-MM-DD HH:MM:SS UTC".
export const when = (iso) => (iso || "").replace("T", " ").replace(/(\.\d+)?\+00:00$/, " UTC");

// ------------------------------------------------------------------ the served rule

let served = null;      // {significant, decimals: {unit: d}, exponent_after, unit_to_mm: {unit: factor}}

export function setLengthRule(rule) { served = rule; }

export function lengthRule() {
  if (!served) throw new Error("the length rule (length_format of GET /api/features) is not loaded");
  return served;
}

// Factor that turns one `units` into millimetres (eyetohand.core.units.UNIT_TO_MM).
export function unitToMm(units) { return lengthRule().unit_to_mm[units] ?? 1; }

// The unit's own decimals (its resolution, the same length in every unit); an unknown unit as mm,
// as eyetohand.core.formatting does.
export function unitDecimals(units) { const d = lengthRule().decimals; return d[units] ?? d.mm; }

// eyetohand.core.formatting.length_decimals: the unit's decimals, or more for `significant` digits
// of the smallest non-zero value.
export function lengthDecimals(values, units) {
  const base = unitDecimals(units);
  const finite = values.filter((v) => typeof v === "number" && Number.isFinite(v) && v !== 0).map(Math.abs);
  if (!finite.length) return base;
  return Math.max(base, lengthRule().significant - 1 - Math.floor(Math.log10(Math.min(...finite))));
}

// `x` as eyetohand.core.formatting.format_lengths prints it in a group of lengths whose smallest
// non-zero magnitude is `scale`: fixed decimals, or significant digits in exponent form when the
// group is far below the unit's resolution.  "–" for no number; no "-0".
export function lengthText(x, units, scale) {
  if (x === null || x === undefined || !Number.isFinite(x)) return "–";
  const d = lengthDecimals([scale], units);
  if (d <= unitDecimals(units) + lengthRule().exponent_after) return fixedText(x, d);
  const s = pyGeneral(x, lengthRule().significant);
  return s === "-0" ? "0" : s;
}

// The size a calibration's lengths are printed at: its noise, else its expected error on new
// points, else its training rms.
export function scaleOf(view) {
  const d = view.diagnostics || {}, m = view.metrics || {}, e = view.expected_error || {};
  return [d.noise_sigma, e.rms, m.rms].find((x) => typeof x === "number" && x > 0);
}

// A length of a calibration view (its units and its scale).
export const fmtLen = (x, view) => lengthText(x, view.units, scaleOf(view));

// `x` with `d` decimals; "–" for no number; no "-0".
export function fixedText(x, d) {
  if (x === null || x === undefined || !Number.isFinite(x)) return "–";
  const s = pyFixed(x, d);
  return /^-0\.?0*$/.test(s) ? s.slice(1) : s;
}

// A robot position: the unit's resolution, as `eyetohand map` prints one.
export const positionText = (x, units) => fixedText(x, unitDecimals(units));

// ------------------------------------------------------------------ Python's digits

// JavaScript rounds a value exactly halfway between two outputs (a binary fraction such as 0.03125)
// away from zero, Python's format to even.  `rounded` is JavaScript's conversion, `exact` the same
// conversion with `extra` more digits (all of a tie's).
function evenTie(rounded, exact, extra) {
  const [digits, exp] = exact.split("e");
  if (!/^50*$/.test(digits.slice(-extra))) return rounded;
  const kept = digits.slice(0, -extra).replace(/\.$/, "");
  return /[02468]$/.test(kept) ? kept + (exp === undefined ? "" : `e${exp}`) : rounded;
}

const EXTRA = 25;

// f"{x:.{d}f}"
export function pyFixed(x, d) {
  return evenTie(x.toFixed(d), x.toFixed(Math.min(100, d + EXTRA)), Math.min(100, d + EXTRA) - d);
}

// f"{x:.{p}g}"
export function pyGeneral(x, p) {
  if (x === 0) return Object.is(x, -0) ? "-0" : "0";
  const f = Math.min(100, p - 1 + EXTRA);
  const [mant, e] = evenTie(x.toExponential(p - 1), x.toExponential(f), f - (p - 1)).split("e");
  const exp = Number(e);
  const strip = (s) => (s.includes(".") ? s.replace(/0+$/, "").replace(/\.$/, "") : s);
  if (exp < -4 || exp >= p) return `${strip(mant)}e${exp < 0 ? "-" : "+"}${String(Math.abs(exp)).padStart(2, "0")}`;
  return strip(pyFixed(x, p - 1 - exp));
}
