// eyetohand page, step 1 from images: the images and the robot log sent to POST /api/detect, and
// each image shown with what the library's detection found drawn over it.

import { $, el, setStatus } from "./dom.js";
import { fmt } from "./format.js";
import { svg } from "./plot.js";
import { dropPairs, usePairs } from "./pairs.js";

// eyetohand.imaging.detect.IMAGE_EXTENSIONS (tests/test_browser.py checks the copy against it)
export const IMAGE_EXTENSIONS = [".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"];

// Say which file is in the wrong field before sending (the server would only see "no images"):
// the message, or null when the files are in their fields.
function misplaced(images, robot) {
  const exts = IMAGE_EXTENSIONS;
  const isImage = (f) => exts.some((x) => f.name.toLowerCase().endsWith(x));
  const notImages = [...images].filter((f) => !isImage(f)).map((f) => f.name);
  if (notImages.length) {
    return `${notImages.join(", ")}: not ${notImages.length > 1 ? "images" : "an image"} (Images takes ` +
      `${exts.join(", ")} files)${notImages.some((n) => /\.(csv|txt)$/i.test(n)) ? "; a robot log goes in Robot log CSV" : ""}.`;
  }
  if (isImage(robot)) return `${robot.name}: an image, not a robot log; Robot log CSV takes the CSV with columns image,x,y,z.`;
  return null;
}

async function detectImages(ev) {
  ev.preventDefault();
  const images = $("#det-images").files, robot = $("#det-robot").files[0];
  if (!images.length || !robot) { setStatus($("#pairs-status"), "choose the images and the robot log first", "error"); return; }
  const wrong = misplaced(images, robot);
  if (wrong) { dropPairs(wrong); return; }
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
let detectionUrls = [];
async function drawDetections(files, detections) {
  for (const u of detectionUrls) URL.revokeObjectURL(u);
  detectionUrls = [];
  const figs = [];
  for (const [i, d] of detections.entries()) figs.push(await detectionFigure(files.find((f) => f.name === d.image) || files[i], d));
  $("#detect-overlay").replaceChildren(...figs);
  $("#detect-overlay").hidden = figs.length === 0;
}

async function detectionFigure(file, d) {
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
  return fig;
}

export function wireDetect() {
  $("#detect-box").addEventListener("submit", detectImages);
}
