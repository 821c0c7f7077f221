// @ts-check
/**
 * Draws the annotate canvas: a base image (feature map or stack) and overlays (pseudo-label,
 * uncertainty, current labels, error, conflict diff), each a grid-sized offscreen canvas composited
 * with nearest-neighbour scaling and horizontal wrap.
 *
 * Layers are drawn in insertion order. Everything below the first `live` layer (base, pseudo-label:
 * they do not change while painting) is composited once per view into a screen-sized
 * cache; a brush frame then repaints only the dirty rectangle of the label canvas and re-blits
 * that rectangle of the screen (cache + live layers), so a frame costs the brush's area, not the
 * screen's or the grid's.
 */

import { UNLABELLED } from "./labelbuffer.js";

/**
 * @typedef {Object} Layer
 * @property {HTMLCanvasElement|OffscreenCanvas|HTMLImageElement|ImageBitmap} canvas grid-sized
 * @property {number} opacity 0..1
 * @property {boolean} visible
 * @property {boolean} [live] changes while painting (labels, error, diff): never cached
 */

/** @typedef {{r0:number,r1:number,c0:number,c1:number}} Rect inclusive grid rows/cols */

/**
 * A class palette as packed little-endian RGBA words; 255 (not labelled) is transparent.
 * @param {Array<{id:number,color:string}>} classes colours as #rrggbb
 * @param {number} alpha 0..255
 * @returns {Uint32Array}
 */
export function packPalette(classes, alpha = 255) {
  const pal = new Uint32Array(256);
  for (const c of classes) {
    const r = parseInt(c.color.slice(1, 3), 16), g = parseInt(c.color.slice(3, 5), 16), b = parseInt(c.color.slice(5, 7), 16);
    pal[c.id] = ((alpha << 24) | (b << 16) | (g << 8) | r) >>> 0;
  }
  pal[UNLABELLED] = 0;
  return pal;
}

/** @param {number} w @param {number} h @returns {HTMLCanvasElement} */
export function makeCanvas(w, h) {
  const c = document.createElement("canvas");
  c.width = w;
  c.height = h;
  return c;
}

/**
 * Paint class ids into a canvas through a palette, only inside the given rows/cols.
 * @param {HTMLCanvasElement} target grid-sized canvas
 * @param {Uint8Array} ids H*W
 * @param {Uint32Array} palette
 * @param {Rect} [rect] inclusive; whole grid if absent
 */
export function paintIds(target, ids, palette, rect) {
  const w = target.width, h = target.height;
  const { r0, r1, c0, c1 } = rect || { r0: 0, r1: h - 1, c0: 0, c1: w - 1 };
  const rw = c1 - c0 + 1, rh = r1 - r0 + 1;
  const ctx = /** @type {CanvasRenderingContext2D} */ (target.getContext("2d"));
  const img = ctx.createImageData(rw, rh);
  const out = new Uint32Array(img.data.buffer);
  for (let r = 0; r < rh; r++) {
    const src = (r0 + r) * w + c0;
    const dst = r * rw;
    for (let c = 0; c < rw; c++) out[dst + c] = palette[ids[src + c]];
  }
  ctx.putImageData(img, c0, r0);
}

export class Renderer {
  /** @param {HTMLCanvasElement} screen @param {number} gridH @param {number} gridW */
  constructor(screen, gridH, gridW) {
    this.screen = screen;
    this.ctx = /** @type {CanvasRenderingContext2D} */ (screen.getContext("2d", { alpha: false }));
    this.gridH = gridH;
    this.gridW = gridW;
    /** @type {Map<string, Layer>} drawn in insertion order */
    this.layers = new Map();
    /** @type {HTMLCanvasElement} the static layers composited at screen resolution */
    this._under = makeCanvas(1, 1);
    this._underKey = "";
    this._pending = false;
    /** @type {Rect[]|null} dirty grid rects of the next frame; null = whole screen */
    this._dirty = [];
    /** @type {(() => void)|null} called after each frame (e.g. the minimap) */
    this.afterDraw = null;
  }

  /** @param {string} name @param {Layer} layer */
  setLayer(name, layer) {
    this.layers.set(name, layer);
    this.invalidate();
  }

  /** Layer settings (visibility, opacity, content of a static layer) changed: rebuild the cache. */
  invalidate() { this._underKey = ""; }

  /** @returns {[Layer[], Layer[]]} the cached (static) layers and the live ones (from the first live layer on) */
  _split() {
    const all = [...this.layers.values()];
    const k = all.findIndex((l) => l.live);
    return k < 0 ? [all, []] : [all.slice(0, k), all.slice(k)];
  }

  /**
   * @param {CanvasRenderingContext2D} ctx @param {Layer[]} layers
   * @param {import('./viewport.js').Viewport} vp
   */
  _composite(ctx, layers, vp) {
    const w = this.gridW * vp.scale, h = this.gridH * vp.scale;
    const xs = vp.copies(this.screen.width);
    for (const layer of layers) {
      if (!layer.visible || layer.opacity <= 0) continue;
      ctx.globalAlpha = layer.opacity;
      for (const x of xs) ctx.drawImage(layer.canvas, x, vp.oy, w, h);
    }
    ctx.globalAlpha = 1;
  }

  /** @param {import('./viewport.js').Viewport} vp */
  _refreshUnder(vp) {
    const { width, height } = this.screen;
    const key = `${width}x${height}@${vp.scale},${vp.ox},${vp.oy}`;
    if (key === this._underKey) return;
    const c = this._under;
    if (c.width !== width || c.height !== height) { c.width = width; c.height = height; }
    const ctx = /** @type {CanvasRenderingContext2D} */ (c.getContext("2d", { alpha: false }));
    ctx.imageSmoothingEnabled = false;
    ctx.globalAlpha = 1;
    ctx.fillStyle = "#111";
    ctx.fillRect(0, 0, width, height);
    this._composite(ctx, this._split()[0], vp);
    this._underKey = key;
  }

  /** Redraw the whole screen. @param {import('./viewport.js').Viewport} vp */
  draw(vp) {
    this._refreshUnder(vp);
    const { ctx } = this;
    ctx.imageSmoothingEnabled = false;
    ctx.globalAlpha = 1;
    ctx.drawImage(this._under, 0, 0);
    this._composite(ctx, this._split()[1], vp);
    if (this.afterDraw) this.afterDraw();
  }

  /**
   * Redraw only where grid rectangles changed (every wrapped copy of them on screen).
   * @param {import('./viewport.js').Viewport} vp @param {Rect[]} rects
   */
  drawRects(vp, rects) {
    this._refreshUnder(vp);
    const { ctx, screen } = this;
    const s = vp.scale;
    ctx.save();
    ctx.beginPath();
    let any = false;
    for (const x of vp.copies(screen.width)) {
      for (const r of rects) {
        const x0 = Math.max(0, Math.floor(x + r.c0 * s)), x1 = Math.min(screen.width, Math.ceil(x + (r.c1 + 1) * s));
        const y0 = Math.max(0, Math.floor(vp.oy + r.r0 * s)), y1 = Math.min(screen.height, Math.ceil(vp.oy + (r.r1 + 1) * s));
        if (x1 <= x0 || y1 <= y0) continue;
        ctx.rect(x0, y0, x1 - x0, y1 - y0);
        any = true;
      }
    }
    if (any) {
      ctx.clip();
      ctx.imageSmoothingEnabled = false;
      ctx.globalAlpha = 1;
      ctx.drawImage(this._under, 0, 0);
      this._composite(ctx, this._split()[1], vp);
    }
    ctx.restore();
    if (this.afterDraw) this.afterDraw();
  }

  /**
   * Draw on the next animation frame, coalescing requests.
   * @param {import('./viewport.js').Viewport} vp
   * @param {Rect} [rect] only this grid rectangle changed; omitted = everything
   */
  request(vp, rect) {
    if (!rect) this._dirty = null;
    else if (this._dirty) this._dirty.push(rect);
    if (this._pending) return;
    this._pending = true;
    requestAnimationFrame(() => {
      this._pending = false;
      const dirty = this._dirty;
      this._dirty = [];
      if (dirty === null) this.draw(vp);
      else if (dirty.length) this.drawRects(vp, dirty);
    });
  }
}
