// @ts-check
/**
 * Brush-stroke frame benchmark on the real engine modules (no server): each frame is one brush
 * segment (LabelBuffer.segment), the label layer repainted (dirty rectangle, or the whole grid for
 * the baseline) and the canvas composited (base + pseudo-label + labels + uncertainty). A 1-pixel
 * read-back ends each frame so Chromium rasterises what was drawn before the clock stops.
 */

import { LabelBuffer } from "../js/labelbuffer.js";
import { Renderer, makeCanvas, packPalette, paintIds } from "../js/renderer.js";
import { Viewport } from "../js/viewport.js";
import { colormapLut, paintScalar } from "../js/colormap.js";

const CLASSES = [
  { id: 0, color: "#000000" }, { id: 1, color: "#1b9e77" }, { id: 2, color: "#d95f02" },
  { id: 3, color: "#7570b3" }, { id: 4, color: "#e7298a" }, { id: 5, color: "#66a61e" },
];

/**
 * @param {number} h @param {number} w
 * @returns {HTMLCanvasElement} a base map with structure (so drawImage cannot shortcut a flat colour)
 */
function baseCanvas(h, w) {
  const c = makeCanvas(w, h);
  const ctx = /** @type {CanvasRenderingContext2D} */ (c.getContext("2d"));
  const img = ctx.createImageData(w, h);
  const d = img.data;
  for (let r = 0; r < h; r++) {
    for (let col = 0; col < w; col++) {
      const i = (r * w + col) * 4;
      d[i] = (col * 7) & 255;
      d[i + 1] = (r * 5) & 255;
      d[i + 2] = ((r ^ col) * 3) & 255;
      d[i + 3] = 255;
    }
  }
  ctx.putImageData(img, 0, 0);
  return c;
}

/**
 * @param {{height:number, width:number, segments:number, radius:number, mode:"dirty"|"full-composite"|"full", zoom:number}} opts
 *   zoom: screen pixels per grid pixel; 0 = fit the whole grid
 * @returns {Promise<{frames:number[], segmentMs:number[], pixelsChanged:number}>}
 */
async function strokeBench(opts) {
  const { height: h, width: w, segments, radius, mode, zoom } = opts;
  const screen = /** @type {HTMLCanvasElement} */ (document.getElementById("screen"));
  const buf = new LabelBuffer(h, w);
  const palette = packPalette(CLASSES);
  const labels = makeCanvas(w, h);
  const pseudo = makeCanvas(w, h);
  const mi = makeCanvas(w, h);
  const pseudoIds = new Uint8Array(h * w);
  for (let i = 0; i < pseudoIds.length; i++) pseudoIds[i] = 1 + ((i % w) * 5 / w | 0);
  paintIds(pseudo, pseudoIds, palette);
  const miValues = new Float32Array(h * w);
  for (let i = 0; i < miValues.length; i++) miValues[i] = Math.abs(Math.sin(i * 0.001));
  paintScalar(mi, miValues, colormapLut("inferno"), 1);
  paintIds(labels, buf.data, palette);

  const renderer = new Renderer(screen, h, w);
  renderer.setLayer("base", { canvas: baseCanvas(h, w), opacity: 1, visible: true });
  renderer.setLayer("pseudo", { canvas: pseudo, opacity: 0.3, visible: true });
  // as the annotate view stacks them, with the uncertainty overlay on (drawn above the labels)
  renderer.setLayer("labels", { canvas: labels, opacity: 0.6, visible: true, live: true });
  renderer.setLayer("mi", { canvas: mi, opacity: 0.4, visible: true });
  const vp = new Viewport(h, w);
  vp.fit(screen.width, screen.height);
  if (zoom > 0) {
    vp.scale = zoom;
    vp.centreOn(h / 2, w / 2, screen.width, screen.height);
  }
  const probe = /** @type {CanvasRenderingContext2D} */ (screen.getContext("2d"));
  renderer.draw(vp);
  probe.getImageData(0, 0, 1, 1);

  // a wavy stroke across the visible part of the grid, one segment per frame
  const [rTop, cLeft] = vp.toGrid(0, 0);
  const [rBottom, cRight] = vp.toGrid(screen.width, screen.height);
  const r0 = Math.max(radius, rTop), r1 = Math.min(h - radius, rBottom);
  const c0 = cLeft + radius, c1 = cRight - radius;
  /** @param {number} t */
  const at = (t) => [r0 + (r1 - r0) * (0.5 + 0.4 * Math.sin(t * 6 * Math.PI)), c0 + (c1 - c0) * t];
  const frames = [], segmentMs = [];
  let changed = 0;
  let [pr, pc] = at(0);
  for (let s = 1; s <= segments; s++) {
    const [nr, nc] = at(s / segments);
    const t0 = performance.now();
    const ch = buf.segment(pr, pc, nr, nc, radius, 1 + (s % 5), null, "brush");
    const t1 = performance.now();
    if (ch) changed += ch.index.length;
    if (mode === "dirty") {
      if (ch) {
        paintIds(labels, buf.data, palette, ch.rect);
        renderer.drawRects(vp, [ch.rect]);
      }
    } else {
      // baselines: every layer re-composited from the grid canvases, the label canvas repainted
      // in its dirty rectangle ("full-composite") or whole ("full")
      if (mode === "full") paintIds(labels, buf.data, palette);
      else if (ch) paintIds(labels, buf.data, palette, ch.rect);
      renderer.invalidate();
      renderer.draw(vp);
    }
    probe.getImageData(0, 0, 1, 1);
    frames.push(performance.now() - t0);
    segmentMs.push(t1 - t0);
    [pr, pc] = [nr, nc];
    // yield to the event loop now and then, as a real pointer stream would
    if (s % 20 === 0) await new Promise((res) => setTimeout(res, 0));
  }
  return { frames, segmentMs, pixelsChanged: changed };
}

/** @type {any} */ (window).strokeBench = strokeBench;
/** @type {any} */ (window).benchReady = true;
