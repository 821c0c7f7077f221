// @ts-check
/**
 * 2D <-> 3D linking with the 3D viewer (a separate process) through the server's focus channel,
 * `/api/v1/scans/{id}/focus`: a region shown here — the review item that opened the view, or what
 * is on screen when "Show in 3D" is pressed — is posted for the viewer to highlight; the pixel of
 * a point picked in the viewer is long-polled and the canvas centred on it.
 */

import * as api from "../api.js";
import { h, toast } from "../dom.js";

const WAIT_S = 20;
const RETRY_MS = 2000;

/**
 * @typedef {Object} LinkDeps
 * @property {number} scanId
 * @property {number} H grid rows
 * @property {number} W grid columns
 * @property {() => api.Region} visible the grid region on screen (cols unwrapped)
 * @property {(row: number, col: number) => void} centre centre the canvas on a grid pixel
 */

/**
 * Server bbox [row0, col0, row1, col1] of a region: rows clamped, columns taken modulo W
 * (col0 > col1 wraps around the azimuth); a region as wide as the grid covers all of it.
 * @param {api.Region} r @param {number} H @param {number} W @returns {number[]}
 */
export function toBbox(r, H, W) {
  const row0 = Math.min(H - 1, Math.max(0, Math.floor(r.row0)));
  const row1 = Math.max(row0 + 1, Math.min(H, Math.ceil(r.row1)));
  const c0 = Math.floor(r.col0), c1 = Math.ceil(r.col1);
  if (c1 - c0 >= W) return [row0, 0, row1, W];
  const mod = (/** @type {number} */ c) => ((c % W) + W) % W;
  return [row0, mod(c0), row1, mod(c1) || W];
}

/**
 * Start the link; returns the "Show in 3D" button (for the toolbar), `sendRegion` and `stop`.
 * The button's `data-link` is "starting", then "listening" once older viewer picks are skipped.
 * @param {LinkDeps} d
 */
export function linkViewer(d) {
  const { scanId, H, W } = d;
  const controller = new AbortController();
  let stopped = false;
  let after = 0;
  const url = `/scans/${scanId}/focus`;

  /** @param {api.Region} region @param {"canvas"|"review"} [source] */
  async function sendRegion(region, source = "canvas") {
    try {
      await api.json(url, { method: "POST", json: { kind: "region", bbox: toBbox(region, H, W), source } });
      if (source === "canvas") toast("Region sent to the 3D viewer");
    } catch (e) {
      if (source === "canvas") toast(`3D viewer link: ${e instanceof Error ? e.message : e}`, "error");
    }
  }

  const button = /** @type {HTMLButtonElement} */ (h("button", {
    id: "show-3d", class: "ghost", "data-link": "starting",
    title: "Highlight what is on screen in the 3D viewer", onclick: () => sendRegion(d.visible()),
  }, "Show in 3D"));

  async function listen() {
    try {  // start after the latest pick: an old one should not move a freshly opened view
      /** @type {{seq: number}|null} */
      const latest = await api.json(`${url}?kind=pixel`, { signal: controller.signal });
      if (latest) after = latest.seq;
    } catch { /* the loop below retries */ }
    button.dataset.link = "listening";
    while (!stopped) {
      try {
        /** @type {{seq: number, row: number, col: number}|null} */
        const f = await api.json(`${url}?kind=pixel&after=${after}&wait=${WAIT_S}`, { signal: controller.signal });
        if (f && !stopped) {
          after = f.seq;
          d.centre(f.row, f.col);
          toast(`Centred on pixel (${f.row}, ${f.col}) picked in the 3D viewer`);
        }
      } catch {
        if (stopped) return;
        await new Promise((res) => setTimeout(res, RETRY_MS));
      }
    }
  }
  listen();

  return {
    button,
    sendRegion,
    stop() {
      stopped = true;
      controller.abort();
    },
  };
}
