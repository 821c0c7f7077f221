// @ts-check
/**
 * The painting tools as operations on the label buffer: brush/eraser segments, flood fill (same
 * pseudo-label region, same current class, or similar base-map colour), polygon and lasso fill,
 * accepting the pseudo-label (in a box, or wherever the confidence reaches a threshold), and the
 * eyedropper. Each edit returns a Change for the history, the renderer and the effort log.
 * Pixels without a point (no laser return) are locked.
 */

import { UNLABELLED } from "../labelbuffer.js";

/** @typedef {"brush"|"eraser"|"fill"|"polygon"|"lasso"|"accept"|"picker"} ToolId */
/** @typedef {"pseudo"|"class"|"feature"} FillMode */

/** A fill changing more pixels than this asks first (a click should not relabel the scan). */
export const FILL_CONFIRM_PIXELS = 20000;

/** @type {Array<{id: ToolId, label: string, keys: string[], icon: string}>} icon: an SVG path (16×16, stroked) */
export const TOOLS = [
  { id: "brush", label: "Brush", keys: ["b"], icon: "M2.5 13.5c2.5 0 3.5-1 3.5-3l6.5-6.5 1.5 1.5-6.5 6.5c0 1.5-2 2-5 1.5z" },
  { id: "eraser", label: "Eraser", keys: ["e"], icon: "M2 10.5l6.5-6.5 5 5-4.5 4.5H5.5zM5 7.5l5 5M9 13.5h5" },
  { id: "fill", label: "Flood fill", keys: ["f"], icon: "M2.5 8l5.5-5.5 5.5 5.5-5.5 5.5zM2.5 8h11M14 10.5c.8 1.4.8 2.6 0 3.5" },
  { id: "polygon", label: "Polygon fill (click vertices, Enter or double-click closes)", keys: ["p"], icon: "M8 2l6 4.5-2.2 7.5H4.2L2 6.5z" },
  { id: "lasso", label: "Lasso fill (drag a freehand outline)", keys: ["o"], icon: "M8 2.5c3.6 0 6 1.8 6 4s-2.7 4-6 4-6-1.8-6-4 2.4-4 6-4zM4.5 10c-1 1.5-.5 3.5 2 3.5" },
  { id: "accept", label: "Accept pseudo-label in a box (drag)", keys: ["a"], icon: "M1.5 1.5h13v13h-13zM4.5 8l2.5 2.5 4.5-5" },
  { id: "picker", label: "Class picker / eyedropper (or Alt+click)", keys: ["i"], icon: "M10.5 2l3.5 3.5-2 2-1-1-6 6H3v-2l6-6-1-1z" },
];

/** @type {Record<FillMode, string>} */
export const FILL_MODES = {
  pseudo: "same pseudo-label region",
  class: "same current class and similar features",
  feature: "similar feature colour",
};

export class Painter {
  /**
   * @param {import('../labelbuffer.js').LabelBuffer} buffer
   * @param {import('./layers.js').ScanLayers} layers
   */
  constructor(buffer, layers) {
    this.buffer = buffer;
    this.layers = layers;
    /** @type {ToolId} */ this.tool = "brush";
    this.classId = 1;
    this.radius = 4; // grid pixels
    /** @type {FillMode} */ this.fillMode = "class";
    this.tolerance = 24; // feature fill: max RGB distance to the seed
    this.threshold = 0.9; // accept where confidence >= threshold
    this.onlyUnlabelled = true; // threshold accept leaves painted pixels alone
    /** @type {Uint8ClampedArray|null} base pixels for the feature fill */
    this.features = null;
  }

  /** @param {number} row @param {number} col @returns {number} flat index of the pixel under a grid point */
  index(row, col) {
    const r = Math.min(this.buffer.height - 1, Math.max(0, Math.floor(row)));
    return r * this.buffer.width + this.buffer.wrap(Math.floor(col));
  }

  /** @param {number} row @param {number} col */
  inside(row, col) { return row >= 0 && row < this.buffer.height && Number.isFinite(col); }

  /** Brush or eraser from one grid point to the next. */
  segment(/** @type {number} */ r0, /** @type {number} */ c0, /** @type {number} */ r1, /** @type {number} */ c1) {
    const erase = this.tool === "eraser";
    return this.buffer.segment(r0, c0, r1, c1, this.radius, erase ? UNLABELLED : this.classId, this.layers.locked, erase ? "eraser" : "brush");
  }

  /** Flood fill from a pixel by the current fill mode. @param {number} row @param {number} col */
  fill(row, col) {
    if (!this.inside(row, col)) return null;
    const b = this.buffer;
    const seed = this.index(row, col);
    const labels = b.data;
    /** @type {(s:number, i:number) => boolean} */
    let same;
    if (this.fillMode === "pseudo") {
      const pseudo = this.layers.pseudo;
      if (!pseudo) return null;
      same = (s, i) => pseudo[i] === pseudo[s];
    } else if (this.fillMode === "feature") {
      const f = this.features;
      if (!f) return null;
      const t2 = this.tolerance * this.tolerance;
      const sr = f[seed * 4], sg = f[seed * 4 + 1], sb = f[seed * 4 + 2];
      same = (_s, i) => {
        const dr = f[i * 4] - sr, dg = f[i * 4 + 1] - sg, db = f[i * 4 + 2] - sb;
        return dr * dr + dg * dg + db * db <= t2;
      };
    } else {
      // same current class, bounded by similar features where the base map is loaded: one click
      // on an unlabelled pixel fills the object under it, not every unlabelled pixel of the scan
      const v = labels[seed];
      const f = this.features;
      const t2 = this.tolerance * this.tolerance;
      const sr = f ? f[seed * 4] : 0, sg = f ? f[seed * 4 + 1] : 0, sb = f ? f[seed * 4 + 2] : 0;
      same = f
        ? (_s, i) => {
          if (labels[i] !== v) return false;
          const dr = f[i * 4] - sr, dg = f[i * 4 + 1] - sg, db = f[i * 4 + 2] - sb;
          return dr * dr + dg * dg + db * db <= t2;
        }
        : (_s, i) => labels[i] === v;
    }
    const locked = this.layers.locked;
    const region = locked ? (/** @type {number} */ s, /** @type {number} */ i) => !locked[i] && same(s, i) : same;
    return b.flood(Math.floor(row), Math.floor(col), this.classId, region, locked);
  }

  /** Fill a polygon or lasso outline. @param {Array<[number, number]>} pts grid [row, col] (cols unwrapped) */
  polygon(pts) {
    const ch = this.buffer.polygon(pts, this.classId, this.layers.locked);
    if (ch) ch.tool = this.tool;
    return ch;
  }

  /**
   * Accept the pseudo-label inside a box (inclusive corner points, any order; cols unwrapped).
   * @param {number} ra @param {number} ca @param {number} rb @param {number} cb
   */
  acceptBox(ra, ca, rb, cb) {
    const pseudo = this.layers.pseudo;
    if (!pseudo) return null;
    const w = this.buffer.width;
    const r0 = Math.max(0, Math.floor(Math.min(ra, rb))), r1 = Math.min(this.buffer.height - 1, Math.floor(Math.max(ra, rb)));
    let c0 = Math.floor(Math.min(ca, cb)), c1 = Math.floor(Math.max(ca, cb));
    if (c1 - c0 >= w) c1 = c0 + w - 1;
    /** @type {number[]} */
    const idx = [];
    for (let r = r0; r <= r1; r++) for (let c = c0; c <= c1; c++) idx.push(r * w + this.buffer.wrap(c));
    return this.buffer.apply(idx, (i) => pseudo[i], "accept", this.layers.locked);
  }

  /** Accept the pseudo-label wherever the confidence is at least the threshold. */
  acceptConfident() {
    const { pseudo, confidence } = this.layers;
    if (!pseudo || !confidence) return null;
    const t = this.threshold, data = this.buffer.data, only = this.onlyUnlabelled;
    return this.buffer.acceptFrom(pseudo, (i) => confidence[i] >= t && (!only || data[i] === UNLABELLED), this.layers.locked);
  }

  /** The class under a pixel: the current label, else the pseudo-label. @param {number} row @param {number} col */
  pick(row, col) {
    if (!this.inside(row, col)) return null;
    const i = this.index(row, col);
    const v = this.buffer.data[i];
    if (v !== UNLABELLED) return v;
    return this.layers.pseudo ? this.layers.pseudo[i] : null;
  }
}
