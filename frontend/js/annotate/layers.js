// @ts-check
/**
 * The data layers of one scan as the annotate view uses them: base images (any stack, channel or
 * map rendered as PNG), and the raw arrays behind the overlays and the hover readout
 * (pseudo-label, confidence, mutual information, total uncertainty, ground truth, range, points
 * per pixel), fetched as .npy (exact values) from GET /scans/{id}/layers.
 */

import * as api from "../api.js";

/** @typedef {{name: string, kind: string, png: string}} BaseInfo */

/** Arrays the view needs, by layer name on the server. */
const ARRAYS = /** @type {const} */ ({
  pseudo: "pseudo_label",
  confidence: "confidence",
  mi: "mutual_info",
  entropy: "entropy",
  gt: "ground_truth",
  range: "range_m",
  density: "density",
});

export class ScanLayers {
  /** @param {number} scanId @param {number} height @param {number} width @param {api.LayerInfo[]} infos */
  constructor(scanId, height, width, infos) {
    this.scanId = scanId;
    this.height = height;
    this.width = width;
    this.infos = infos;
    /** @type {BaseInfo[]} stacks first, then channels and maps */
    this.bases = infos
      .filter((l) => l.png && (l.kind === "stack" || l.kind === "channel" || l.kind === "map"))
      .map((l) => ({ name: l.name, kind: l.kind, png: /** @type {string} */ (l.png) }));
    /** @type {Map<string, ImageBitmap>} */ this._bitmaps = new Map();
    /** @type {Map<string, Uint8ClampedArray>} */ this._pixels = new Map();
    /** @type {Uint8Array|null} */ this.pseudo = null;
    /** @type {Float32Array|null} */ this.confidence = null;
    /** @type {Float32Array|null} */ this.mi = null;
    /** @type {Float32Array|null} */ this.entropy = null;
    /** @type {Uint8Array|null} */ this.gt = null;
    /** @type {Float32Array|null} */ this.range = null;
    /** @type {Int32Array|null} */ this.density = null;
    /** @type {Uint8Array|null} 1 where a pixel has no point: painting there is refused */
    this.locked = null;
  }

  /** @param {number} scanId @param {number} height @param {number} width */
  static async open(scanId, height, width) {
    return new ScanLayers(scanId, height, width, await api.layers(scanId));
  }

  /** @param {string} name server layer name */
  has(name) { return this.infos.some((l) => l.name === name && l.npy); }

  /** A base image, fetched once. @param {string} name @returns {Promise<ImageBitmap>} */
  async base(name) {
    const cached = this._bitmaps.get(name);
    if (cached) return cached;
    const info = this.bases.find((b) => b.name === name);
    if (!info) throw new Error(`no base layer ${name}`);
    const bmp = await api.fetchBitmap(info.png);
    this._bitmaps.set(name, bmp);
    return bmp;
  }

  /** RGBA pixels of a base image (for the feature-similarity fill). @param {string} name */
  async basePixels(name) {
    const cached = this._pixels.get(name);
    if (cached) return cached;
    const bmp = await this.base(name);
    const c = new OffscreenCanvas(this.width, this.height);
    const ctx = /** @type {OffscreenCanvasRenderingContext2D} */ (c.getContext("2d", { willReadFrequently: true }));
    ctx.drawImage(bmp, 0, 0, this.width, this.height);
    const px = ctx.getImageData(0, 0, this.width, this.height).data;
    this._pixels.set(name, px);
    return px;
  }

  /**
   * Fetch the overlay arrays that exist (in parallel); missing ones stay null.
   * @param {Array<keyof typeof ARRAYS>} [fields] which (default all)
   * @returns {Promise<string[]>} problems (a layer that failed to load), for the status line
   */
  async loadArrays(fields) {
    const n = this.height * this.width;
    /** @type {string[]} */
    const problems = [];
    const wanted = Object.entries(ARRAYS).filter(([f]) => !fields || fields.includes(/** @type {keyof typeof ARRAYS} */ (f)));
    await Promise.all(wanted.map(async ([field, name]) => {
      const info = this.infos.find((l) => l.name === name && l.npy);
      if (!info) return;
      try {
        const arr = await api.fetchNpy(/** @type {string} */ (info.npy));
        if (arr.data.length !== n) throw new Error(`shape ${arr.shape.join("×")}`);
        /** @type {any} */ (this)[field] = arr.data;
      } catch (e) {
        problems.push(`${name}: ${e instanceof Error ? e.message : e}`);
      }
    }));
    if (this.density) {
      const d = this.density;
      const locked = new Uint8Array(n);
      for (let i = 0; i < n; i++) locked[i] = d[i] > 0 ? 0 : 1;
      this.locked = locked;
    }
    return problems;
  }
}
