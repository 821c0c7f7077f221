// @ts-check
/**
 * The minimap: the whole sphere small (base + labels), the part on screen outlined (in two
 * pieces when it straddles the 0/360° seam); click or drag on it to move the view there.
 */

export class Minimap {
  /**
   * @param {HTMLCanvasElement} canvas
   * @param {import('../viewport.js').Viewport} vp
   * @param {() => {width: number, height: number}} screenSize
   * @param {() => void} onMove called after the view moved
   */
  constructor(canvas, vp, screenSize, onMove) {
    this.canvas = canvas;
    this.vp = vp;
    this.screenSize = screenSize;
    /** @type {Array<CanvasImageSource>} drawn in order, full grid each */
    this.sources = [];
    /** @type {HTMLCanvasElement} the sources scaled down, refreshed by update() */
    this._cache = document.createElement("canvas");
    const move = (/** @type {PointerEvent} */ e) => {
      const rect = canvas.getBoundingClientRect();
      const col = ((e.clientX - rect.left) / rect.width) * vp.gridW;
      const row = ((e.clientY - rect.top) / rect.height) * vp.gridH;
      const s = screenSize();
      vp.centreOn(row, col, s.width, s.height);
      onMove();
    };
    canvas.addEventListener("pointerdown", (e) => { canvas.setPointerCapture(e.pointerId); move(e); });
    canvas.addEventListener("pointermove", (e) => { if (e.buttons & 1) move(e); });
  }

  /** Re-render the scaled-down sources (after a stroke or a layer change). */
  update() {
    const { canvas } = this;
    const c = this._cache;
    c.width = canvas.width;
    c.height = canvas.height;
    const ctx = /** @type {CanvasRenderingContext2D} */ (c.getContext("2d"));
    ctx.fillStyle = "#111";
    ctx.fillRect(0, 0, c.width, c.height);
    for (const s of this.sources) ctx.drawImage(s, 0, 0, c.width, c.height);
    this.draw();
  }

  /** Draw the cached map and the viewport outline. */
  draw() {
    const { canvas, vp } = this;
    const ctx = /** @type {CanvasRenderingContext2D} */ (canvas.getContext("2d"));
    ctx.drawImage(this._cache, 0, 0);
    const k = canvas.width / vp.gridW;
    const s = this.screenSize();
    const [r0, c0] = vp.toGrid(0, 0);
    const [r1, c1] = vp.toGrid(s.width, s.height);
    const w = Math.min(vp.gridW, c1 - c0);
    const x = ((((c0 % vp.gridW) + vp.gridW) % vp.gridW)) * k;
    const y = Math.max(0, r0) * k, hgt = (Math.min(vp.gridH, r1) - Math.max(0, r0)) * k;
    ctx.strokeStyle = "#fff";
    ctx.lineWidth = 1.5;
    ctx.strokeRect(x, y, w * k, hgt);
    if (x + w * k > canvas.width) ctx.strokeRect(x - canvas.width, y, w * k, hgt);
  }
}
