// @ts-check
/**
 * How classes are drawn on the canvas: per-class show/hide of the label layer, and the hatching
 * that keeps the pseudo-label overlay from passing for the current labels.
 */

/**
 * Show / hide classes by clearing their entries in `palette` (the packed RGBA palette the label
 * layer is painted with; a hidden class is transparent). `full` keeps every colour.
 * @param {Uint32Array} palette
 */
export function classVisibility(palette) {
  const full = Uint32Array.from(palette);
  /** @type {Set<number>} */
  const hidden = new Set();
  return {
    full,
    hidden,
    /** @param {number} id @returns {boolean} whether the class is shown now */
    toggle(id) {
      if (hidden.has(id)) hidden.delete(id); else hidden.add(id);
      palette[id] = hidden.has(id) ? 0 : full[id];
      return !hidden.has(id);
    },
  };
}

/**
 * Diagonal hatching: clear every pixel off the stripes, so an overlay painted flat becomes
 * stripes `width` pixels wide every `period` (grid pixels; the view scales them).
 * @param {HTMLCanvasElement} canvas @param {number} [period] @param {number} [width]
 */
export function hatch(canvas, period = 4, width = 2) {
  const ctx = /** @type {CanvasRenderingContext2D} */ (canvas.getContext("2d"));
  const img = ctx.getImageData(0, 0, canvas.width, canvas.height);
  const px = new Uint32Array(img.data.buffer);
  for (let r = 0; r < canvas.height; r++) {
    const off = r * canvas.width;
    for (let c = 0; c < canvas.width; c++) if ((r + c) % period >= width) px[off + c] = 0;
  }
  ctx.putImageData(img, 0, 0);
}
