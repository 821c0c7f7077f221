// @ts-check
/**
 * The label mask being edited: H × W uint8 class ids (255 = not labelled) on a sphere whose columns
 * wrap around (azimuth is periodic). Every edit returns a Change (the pixels it touched with their old
 * and new values), which is what undo/redo, the dirty-rect renderer and the effort log consume.
 */

export const UNLABELLED = 255;

/**
 * @typedef {Object} Change
 * @property {Uint32Array} index   flat pixel indices (row * W + col), each once
 * @property {Uint8Array} before   values before the edit
 * @property {Uint8Array} after    values after the edit
 * @property {{r0:number,r1:number,c0:number,c1:number}} rect  bounding rows/cols (inclusive), c0>c1 never
 * @property {string} tool
 */

export class LabelBuffer {
  /**
   * @param {number} height
   * @param {number} width
   * @param {Uint8Array} [data] H*W class ids; copied
   */
  constructor(height, width, data) {
    this.height = height;
    this.width = width;
    this.data = new Uint8Array(height * width);
    if (data) this.data.set(data);
    else this.data.fill(UNLABELLED);
    /** @type {Uint8Array} scratch marks of pixels touched by the edit in progress */
    this._mark = new Uint8Array(height * width);
  }

  /** @param {number} col @returns {number} the column wrapped into [0, W) */
  wrap(col) {
    const w = this.width;
    return ((col % w) + w) % w;
  }

  /**
   * Set pixels to `valueOf(i)` and return the Change (skips pixels already equal or locked).
   * @param {Uint32Array|number[]} idx candidate flat indices (may repeat)
   * @param {(i:number)=>number} valueOf new value per pixel
   * @param {string} tool
   * @param {Uint8Array|null} [locked] H*W, 1 = pixel may not change (Void pixels with no return)
   * @returns {Change|null}
   */
  apply(idx, valueOf, tool, locked = null) {
    const out = [];
    const mark = this._mark;
    for (let k = 0; k < idx.length; k++) {
      const i = idx[k];
      if (mark[i]) continue;
      mark[i] = 1;
      if (locked && locked[i]) continue;
      if (this.data[i] !== valueOf(i)) out.push(i);
    }
    for (let k = 0; k < idx.length; k++) mark[idx[k]] = 0;
    if (!out.length) return null;
    const index = Uint32Array.from(out);
    const before = new Uint8Array(index.length);
    const after = new Uint8Array(index.length);
    let r0 = Infinity, r1 = -1, c0 = Infinity, c1 = -1;
    const w = this.width;
    for (let k = 0; k < index.length; k++) {
      const i = index[k];
      before[k] = this.data[i];
      after[k] = valueOf(i);
      this.data[i] = after[k];
      const r = (i / w) | 0, c = i - r * w;
      if (r < r0) r0 = r;
      if (r > r1) r1 = r;
      if (c < c0) c0 = c;
      if (c > c1) c1 = c;
    }
    return { index, before, after, rect: { r0, r1, c0, c1 }, tool };
  }

  /**
   * Pixels of a disc of `radius` (grid pixels) centred at fractional (row, col): every pixel whose
   * centre lies within the radius, plus always the pixel under the centre (a 1-pixel brush paints
   * one pixel wherever it lands); columns wrap.
   * @param {number} row @param {number} col @param {number} radius
   * @param {number[]} into accumulator of flat indices
   */
  disc(row, col, radius, into) {
    const w = this.width;
    const r2 = radius * radius;
    const rMin = Math.max(0, Math.floor(row - radius));
    const rMax = Math.min(this.height - 1, Math.ceil(row + radius));
    for (let r = rMin; r <= rMax; r++) {
      const dy = r + 0.5 - row;
      if (dy * dy > r2) continue;
      const half = Math.sqrt(r2 - dy * dy);
      const cStart = Math.ceil(col - half - 0.5);
      const cEnd = Math.floor(col + half - 0.5);
      const base = r * w;
      for (let c = cStart; c <= cEnd; c++) into.push(base + this.wrap(c));
    }
    const rc = Math.floor(row);
    if (rc >= 0 && rc < this.height) into.push(rc * w + this.wrap(Math.floor(col)));
  }

  /**
   * A brush segment from (r0,c0) to (r1,c1): discs stamped every half radius along the segment.
   * @param {number} r0 @param {number} c0 @param {number} r1 @param {number} c1
   * @param {number} radius @param {number} value class id, or UNLABELLED for the eraser
   * @param {Uint8Array|null} locked
   * @param {string} tool
   * @returns {Change|null}
   */
  segment(r0, c0, r1, c1, radius, value, locked, tool) {
    const len = Math.hypot(r1 - r0, c1 - c0);
    const steps = Math.max(1, Math.ceil(len / Math.max(0.5, radius / 2)));
    /** @type {number[]} */
    const idx = [];
    for (let s = 0; s <= steps; s++) {
      const t = s / steps;
      this.disc(r0 + (r1 - r0) * t, c0 + (c1 - c0) * t, radius, idx);
    }
    return this.apply(idx, () => value, tool, locked);
  }

  /**
   * Flood fill from a seed over the 4-connected region where `same(i)` holds; columns wrap.
   * @param {number} row @param {number} col @param {number} value
   * @param {(seed:number, i:number)=>boolean} same region criterion relative to the seed pixel
   * @param {Uint8Array|null} locked
   * @param {number} [maxPixels] safety cap
   * @returns {Change|null}
   */
  flood(row, col, value, same, locked, maxPixels = 4e6) {
    const w = this.width, h = this.height;
    const seed = row * w + this.wrap(col);
    const seen = new Uint8Array(w * h);
    const stack = [seed];
    /** @type {number[]} */
    const region = [];
    seen[seed] = 1;
    while (stack.length && region.length < maxPixels) {
      const i = /** @type {number} */ (stack.pop());
      region.push(i);
      const r = (i / w) | 0, c = i - r * w;
      const nb = [
        r * w + (c + 1 === w ? 0 : c + 1),
        r * w + (c === 0 ? w - 1 : c - 1),
        r > 0 ? i - w : -1,
        r < h - 1 ? i + w : -1,
      ];
      for (const j of nb) {
        if (j < 0 || seen[j]) continue;
        seen[j] = 1;
        if (same(seed, j)) stack.push(j);
      }
    }
    return this.apply(region, () => value, "fill", locked);
  }

  /**
   * Fill a polygon (even-odd rule, pixel centres) given in grid coordinates; the polygon may extend
   * past column W or below 0 (it was drawn across the seam) and wraps.
   * @param {Array<[number, number]>} pts [row, col] vertices
   * @param {number} value @param {Uint8Array|null} locked
   * @returns {Change|null}
   */
  polygon(pts, value, locked) {
    if (pts.length < 3) return null;
    const rows = pts.map((p) => p[0]);
    const rMin = Math.max(0, Math.floor(Math.min(...rows)));
    const rMax = Math.min(this.height - 1, Math.ceil(Math.max(...rows)));
    /** @type {number[]} */
    const idx = [];
    for (let r = rMin; r <= rMax; r++) {
      const y = r + 0.5;
      /** @type {number[]} */
      const xs = [];
      for (let k = 0; k < pts.length; k++) {
        const [ya, xa] = pts[k];
        const [yb, xb] = pts[(k + 1) % pts.length];
        if ((ya <= y && yb > y) || (yb <= y && ya > y)) xs.push(xa + ((y - ya) / (yb - ya)) * (xb - xa));
      }
      xs.sort((a, b) => a - b);
      for (let k = 0; k + 1 < xs.length; k += 2) {
        for (let c = Math.ceil(xs[k] - 0.5); c <= Math.floor(xs[k + 1] - 0.5); c++) {
          idx.push(r * this.width + this.wrap(c));
        }
      }
    }
    return this.apply(idx, () => value, "polygon", locked);
  }

  /**
   * Copy `source` values where `where(i)` holds (accept the pseudo-label in a region / above a
   * confidence).
   * @param {Uint8Array} source H*W class ids
   * @param {(i:number)=>boolean} where
   * @param {Uint8Array|null} locked
   * @returns {Change|null}
   */
  acceptFrom(source, where, locked) {
    /** @type {number[]} */
    const idx = [];
    for (let i = 0; i < this.data.length; i++) if (where(i)) idx.push(i);
    return this.apply(idx, (i) => source[i], "accept", locked);
  }

  /** Undo a change. @param {Change} ch */
  revert(ch) {
    for (let k = 0; k < ch.index.length; k++) this.data[ch.index[k]] = ch.before[k];
  }

  /** Redo a change. @param {Change} ch */
  replay(ch) {
    for (let k = 0; k < ch.index.length; k++) this.data[ch.index[k]] = ch.after[k];
  }
}
