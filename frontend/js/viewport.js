// @ts-check
/**
 * Zoom and pan of the spherical grid on the screen. Horizontal panning wraps around: the grid is
 * drawn as many times side by side as needed to cover the canvas, and grid columns are taken modulo
 * the width by whoever reads them.
 */

export class Viewport {
  /** @param {number} gridH @param {number} gridW */
  constructor(gridH, gridW) {
    this.gridH = gridH;
    this.gridW = gridW;
    this.scale = 1; // screen pixels per grid pixel
    this.ox = 0; // screen x of grid column 0 (before wrapping)
    this.oy = 0; // screen y of grid row 0
  }

  /** Fit the whole grid in a canvas of the given size. @param {number} cw @param {number} ch */
  fit(cw, ch) {
    this.scale = Math.min(cw / this.gridW, ch / this.gridH);
    this.ox = (cw - this.gridW * this.scale) / 2;
    this.oy = (ch - this.gridH * this.scale) / 2;
  }

  /** @param {number} x @param {number} y screen @returns {[number, number]} fractional [row, col]; col unwrapped */
  toGrid(x, y) {
    return [(y - this.oy) / this.scale, (x - this.ox) / this.scale];
  }

  /** @param {number} row @param {number} col @returns {[number, number]} screen [x, y] */
  toScreen(row, col) {
    return [this.ox + col * this.scale, this.oy + row * this.scale];
  }

  /** Zoom by `factor` keeping the grid point under (x, y) fixed. */
  zoomAt(/** @type {number} */ factor, /** @type {number} */ x, /** @type {number} */ y) {
    const next = Math.min(64, Math.max(0.05, this.scale * factor));
    const k = next / this.scale;
    this.ox = x - (x - this.ox) * k;
    this.oy = y - (y - this.oy) * k;
    this.scale = next;
    this._normalise();
  }

  /** @param {number} dx @param {number} dy screen pixels */
  pan(dx, dy) {
    this.ox += dx;
    this.oy += dy;
    this._normalise();
  }

  /** Centre the view on a grid pixel. */
  centreOn(/** @type {number} */ row, /** @type {number} */ col, /** @type {number} */ cw, /** @type {number} */ ch) {
    this.ox = cw / 2 - (col + 0.5) * this.scale;
    this.oy = ch / 2 - (row + 0.5) * this.scale;
    this._normalise();
  }

  /** Keep ox within one period so the numbers never grow while panning round and round. */
  _normalise() {
    const period = this.gridW * this.scale;
    this.ox = ((this.ox % period) + period) % period - period;
  }

  /** Screen x positions of every copy of the grid that intersects [0, cw). @param {number} cw */
  copies(cw) {
    const period = this.gridW * this.scale;
    const xs = [];
    for (let x = this.ox; x < cw; x += period) if (x + period > 0) xs.push(x);
    return xs;
  }
}
