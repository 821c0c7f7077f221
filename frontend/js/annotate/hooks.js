// @ts-check
/**
 * The annotate view's automation hook, `window.__annotate`, for the browser tests, the benchmarks
 * and the screenshots: read the mask and the overlays' own pixels, find a grid pixel on screen,
 * and the save session's version and dirty flag. Reads only: nothing here changes the view.
 */

/** @param {import('./controller.js').AnnotateController} ctl */
export function automationHooks(ctl) {
  const { buffer, overlays, vp, W, session } = ctl, screen = ctl.dom.screen;
  return {
    /** the class id (255 = unlabelled) at grid pixel (r, c) @param {number} r @param {number} c */
    labelAt: (r, c) => buffer.data[r * W + c],
    /** alpha (0–255) of an overlay's own pixel: what the canvas draws there, before blending @param {import('./overlays.js').OverlayId} oid @param {number} r @param {number} c */
    overlayAlpha: (oid, r, c) => /** @type {CanvasRenderingContext2D} */ (overlays.canvas[oid].getContext("2d")).getImageData(c, r, 1, 1).data[3],
    /** the client (page) coordinates of the centre of grid pixel (r, c), on its copy on screen @param {number} r @param {number} c */
    toClient: (r, c) => {
      const b = screen.getBoundingClientRect(), period = W * vp.scale;
      let [x, y] = vp.toScreen(r + 0.5, c + 0.5);
      while (x < 0) x += period;
      while (x >= screen.width && x - period >= 0) x -= period;
      return [b.left + x, b.top + y];
    },
    version: () => session.baseVersion,
    dirty: () => session.dirty,
  };
}
