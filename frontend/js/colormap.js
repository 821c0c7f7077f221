// @ts-check
/**
 * Colour maps for scalar overlays (mutual information, total uncertainty, confidence): 256-entry
 * packed little-endian RGBA lookup tables, and painting a Float32Array map into a grid canvas.
 * "inferno" is the default; "cividis" is the colour-blind-safe option (perceptually uniform for
 * deuteranopia and protanopia). Low values fade to transparent so the overlay does not hide the base.
 */

/** Stops sampled from matplotlib's maps at 17 evenly spaced positions. */
const STOPS = {
  inferno: [0x000004, 0x0b0724, 0x210c4a, 0x3d0965, 0x57106e, 0x71196e, 0x8a226a, 0xa32c61, 0xbc3754,
    0xd24644, 0xe45a31, 0xf1731d, 0xf98e09, 0xfcac11, 0xf9cb35, 0xf2ea69, 0xfcffa4],
  cividis: [0x00224e, 0x002e6a, 0x1a386f, 0x32436d, 0x434e6c, 0x535a6d, 0x61656f, 0x6f7073, 0x7d7c78,
    0x8c8878, 0x9b9476, 0xaba072, 0xbcae6c, 0xcdbb63, 0xdec958, 0xf0d846, 0xfee838],
};

/** @typedef {keyof typeof STOPS} ColormapName */
export const COLORMAPS = /** @type {ColormapName[]} */ (Object.keys(STOPS));

/**
 * @param {ColormapName} name
 * @param {boolean} [fade] alpha ramps up over the lowest quarter (an overlay that shows where it matters)
 * @returns {Uint32Array} 256 packed RGBA words
 */
export function colormapLut(name, fade = true) {
  const stops = STOPS[name];
  const lut = new Uint32Array(256);
  for (let i = 0; i < 256; i++) {
    const x = (i / 255) * (stops.length - 1);
    const k = Math.min(stops.length - 2, Math.floor(x));
    const t = x - k;
    /** @param {number} shift */
    const ch = (shift) => Math.round(((stops[k] >> shift) & 255) * (1 - t) + ((stops[k + 1] >> shift) & 255) * t);
    const a = fade ? Math.round(255 * Math.min(1, i / 64)) : 255;
    lut[i] = ((a << 24) | (ch(0) << 16) | (ch(8) << 8) | ch(16)) >>> 0;
  }
  return lut;
}

/**
 * The range to normalise a map by: [0, high] with high a robust maximum (99th percentile of the
 * finite values), so one extreme pixel does not wash out the map.
 * @param {Float32Array} values
 * @returns {number}
 */
export function robustMax(values) {
  const step = Math.max(1, Math.floor(values.length / 20000));
  /** @type {number[]} */
  const sample = [];
  for (let i = 0; i < values.length; i += step) if (Number.isFinite(values[i])) sample.push(values[i]);
  if (!sample.length) return 1;
  sample.sort((a, b) => a - b);
  const hi = sample[Math.min(sample.length - 1, Math.floor(sample.length * 0.99))];
  return hi > 0 ? hi : 1;
}

/**
 * Paint a scalar map into a grid-sized canvas through a LUT; NaN is transparent.
 * @param {HTMLCanvasElement} target
 * @param {Float32Array} values H*W
 * @param {Uint32Array} lut
 * @param {number} high value mapped to the top of the LUT (low is 0)
 */
export function paintScalar(target, values, lut, high) {
  const ctx = /** @type {CanvasRenderingContext2D} */ (target.getContext("2d"));
  const img = ctx.createImageData(target.width, target.height);
  const out = new Uint32Array(img.data.buffer);
  const k = 255 / high;
  for (let i = 0; i < values.length; i++) {
    const v = values[i];
    out[i] = Number.isFinite(v) ? lut[Math.max(0, Math.min(255, Math.round(v * k)))] : 0;
  }
  ctx.putImageData(img, 0, 0);
}
