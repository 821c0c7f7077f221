// @ts-check
/**
 * The overlays of the annotate canvas: pseudo-label (hatched), current labels, the two
 * uncertainty maps, the error against ground truth and the diff (a conflict, or a history
 * version). Each is a full-grid canvas (W×H, one canvas pixel per grid pixel) layered on the
 * renderer, with a show/hide checkbox and an opacity slider; an overlay the scan has no data for
 * is disabled.
 */

import { h } from "../dom.js";
import { UNLABELLED } from "../labelbuffer.js";
import { makeCanvas, paintIds } from "../renderer.js";
import { colormapLut, paintScalar, robustMax } from "../colormap.js";
import { tip } from "../keys.js";
import { classVisibility, hatch } from "./classview.js";

/** @typedef {"pseudo"|"mi"|"entropy"|"labels"|"error"|"diff"} OverlayId */
/** @typedef {{id: OverlayId, label: string, key: string, opacity: number, visible: boolean, live?: boolean}} OverlaySpec */

/** @type {OverlaySpec[]} drawn in this order; `live` ones change while painting */
export const OVERLAYS = [
  { id: "pseudo", label: "Pseudo-label", key: "q", opacity: 0.35, visible: true },
  { id: "labels", label: "Current labels", key: "w", opacity: 0.6, visible: true, live: true },
  { id: "mi", label: "Uncertainty: mutual information", key: "m", opacity: 0.75, visible: false },
  { id: "entropy", label: "Uncertainty: total (entropy)", key: "t", opacity: 0.75, visible: false },
  { id: "error", label: "Error against ground truth", key: "x", opacity: 0.85, visible: false, live: true },
  { id: "diff", label: "Conflict diff", key: "d", opacity: 0.9, visible: false, live: true },
];
/** index 1 (a wrong pixel) red, everything else transparent */
const ERROR_PALETTE = (() => { const p = new Uint32Array(256); p[1] = 0xff2020ff; return p; })();

export class Overlays {
  /**
   * @param {{renderer: import('../renderer.js').Renderer, vp: import('../viewport.js').Viewport,
   *   layers: import('./layers.js').ScanLayers, labels: Uint8Array, palette: Uint32Array}} d
   *   `labels` is the edited mask (H×W uint8, row-major, 255 = unlabelled); `palette` the packed
   *   class colours it is painted with (a hidden class is cleared in it)
   */
  constructor(d) {
    this.renderer = d.renderer;
    this.vp = d.vp;
    this.layers = d.layers;
    this.labels = d.labels;
    this.palette = d.palette;
    this.shown = classVisibility(d.palette);
    const { height: H, width: W } = d.layers;
    this.H = H;
    this.W = W;
    /** @type {Record<OverlayId, HTMLCanvasElement>} one grid pixel per canvas pixel */
    this.canvas = {
      pseudo: makeCanvas(W, H), mi: makeCanvas(W, H), entropy: makeCanvas(W, H),
      labels: makeCanvas(W, H), error: makeCanvas(W, H), diff: makeCanvas(W, H),
    };
    /** @type {Record<OverlayId, boolean>} whether the scan has data for it */
    this.available = { pseudo: false, mi: false, entropy: false, labels: true, error: false, diff: false };
    /** @type {Uint8Array} H×W, 1 where labels and ground truth disagree (both labelled) */
    this._errorIds = new Uint8Array(H * W);
    /** @type {Record<string, {input: HTMLInputElement, slider: HTMLInputElement}>} */
    this.controls = {};
    /** @type {HTMLLIElement[]} the layer panel's rows, one per overlay */
    this.rows = OVERLAYS.map((o) => {
      const input = h("input", { type: "checkbox", id: `layer-${o.id}`, checked: o.visible, onchange: () => this.apply(o.id) });
      const slider = h("input", { type: "range", min: 0, max: 1, step: 0.05, value: o.opacity, id: `opacity-${o.id}`, "aria-label": `${o.label} opacity`, oninput: () => this.apply(o.id) });
      this.controls[o.id] = { input, slider };
      return h("li", { "data-overlay": o.id }, h("label", { title: tip(`Show / hide: ${o.label}`, [o.key]) }, input, ` ${o.label} `, h("kbd", {}, o.key.toUpperCase())), slider);
    });
    for (const o of OVERLAYS) this.renderer.setLayer(o.id, { canvas: this.canvas[o.id], opacity: o.opacity, visible: false, live: o.live });
  }

  /** Paint what the scan's arrays hold (after `layers.loadArrays()`), then apply every control. @param {boolean} cividis */
  paintLoaded(cividis) {
    this.repaintLabels();
    const pseudo = this.layers.pseudo;
    if (pseudo) {  // hatched, so it never passes for the labels under it
      paintIds(this.canvas.pseudo, pseudo, this.shown.full);
      hatch(this.canvas.pseudo);
      this.available.pseudo = true;
    }
    if (this.layers.gt) this.available.error = true;
    this.repaintUncertainty(cividis);
    for (const o of OVERLAYS) this.apply(o.id, false);
  }

  /** The label layer (and the error map) of `rect`, or of the whole grid. @param {import('../renderer.js').Rect} [rect] */
  repaintLabels(rect) {
    paintIds(this.canvas.labels, this.labels, this.palette, rect);
    this.repaintError(rect);
  }

  /** @param {boolean} cividis the colour-blind-safe map instead of inferno */
  repaintUncertainty(cividis) {
    const lut = colormapLut(cividis ? "cividis" : "inferno");
    const { mi, entropy } = this.layers;
    if (mi) { paintScalar(this.canvas.mi, mi, lut, robustMax(mi)); this.available.mi = true; }
    if (entropy) { paintScalar(this.canvas.entropy, entropy, lut, robustMax(entropy)); this.available.entropy = true; }
    this.renderer.invalidate();
  }

  /** Recompute the error map in `rect` (only while it is shown). @param {import('../renderer.js').Rect} [rect] */
  repaintError(rect) {
    const gt = this.layers.gt;
    if (!gt || !this.controls.error.input.checked) return;
    const { r0, r1, c0, c1 } = rect || { r0: 0, r1: this.H - 1, c0: 0, c1: this.W - 1 };
    const d = this.labels, ids = this._errorIds, W = this.W;
    for (let r = r0; r <= r1; r++) {
      for (let c = c0; c <= c1; c++) {
        const i = r * W + c;
        ids[i] = gt[i] !== UNLABELLED && d[i] !== UNLABELLED && gt[i] !== d[i] ? 1 : 0;
      }
    }
    paintIds(this.canvas.error, ids, ERROR_PALETTE, rect);
  }

  /** Take an overlay's checkbox and slider into the renderer. @param {OverlayId} oid @param {boolean} [draw] */
  apply(oid, draw = true) {
    const layer = this.renderer.layers.get(oid);
    if (!layer) return;
    const ctl = this.controls[oid];
    ctl.input.disabled = !this.available[oid];
    ctl.slider.disabled = !this.available[oid];
    layer.visible = this.available[oid] && ctl.input.checked;
    layer.opacity = Number(ctl.slider.value);
    if (oid === "error" && layer.visible) this.repaintError();
    this.renderer.invalidate();
    if (draw) this.renderer.request(this.vp);
  }

  /** @param {OverlayId} oid @returns {boolean} false when the scan has no data for it */
  toggle(oid) {
    if (!this.available[oid]) return false;
    this.controls[oid].input.checked = !this.controls[oid].input.checked;
    this.apply(oid);
    return true;
  }

  /** Show the diff overlay painted from `ids` (H×W uint8 indices into `palette`, 255 transparent). @param {Uint8Array} ids @param {Uint32Array} palette */
  showDiff(ids, palette) {
    paintIds(this.canvas.diff, ids, palette);
    this.available.diff = true;
    this.controls.diff.input.checked = true;
    this.apply("diff");
  }

  /** Hide the diff overlay; it stays available while `keep` (a conflict is open). @param {boolean} keep @param {boolean} [draw] */
  hideDiff(keep, draw = true) {
    this.available.diff = keep;
    this.controls.diff.input.checked = false;
    this.apply("diff", draw);
  }

  /** Show or hide one class on the label layer (painting it still works). @param {number} cid @returns {boolean} shown now */
  toggleClass(cid) {
    const shown = this.shown.toggle(cid);
    paintIds(this.canvas.labels, this.labels, this.palette);
    this.renderer.invalidate();
    this.renderer.request(this.vp);
    return shown;
  }
}
