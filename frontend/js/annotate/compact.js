// @ts-check
/**
 * Compact saves: only the box around the pixels changed since the base version goes to the
 * server (PATCH …/labels), so a stroke does not upload the whole mask. The server lays the
 * change onto a newer head when others saved meanwhile (the answer says `merged`).
 */

import * as api from "../api.js";
import { encodeGray8 } from "../png.js";

/** Above this share of the grid the whole mask is sent instead (PUT). */
export const PATCH_MAX_SHARE = 0.25;

/** @typedef {{row0:number, col0:number, row1:number, col1:number}} Box half-open pixel box */

/**
 * The box around the pixels where `a` and `b` (H*W uint8) differ; null when they are equal.
 * @param {Uint8Array} a @param {Uint8Array} b @param {number} height @param {number} width
 * @returns {Box|null}
 */
export function changedBox(a, b, height, width) {
  let row0 = height, row1 = -1, col0 = width, col1 = -1;
  for (let r = 0; r < height; r++) {
    const off = r * width;
    let first = -1, last = -1;
    for (let c = 0; c < width; c++) {
      if (a[off + c] !== b[off + c]) { if (first < 0) first = c; last = c; }
    }
    if (first < 0) continue;
    if (r < row0) row0 = r;
    row1 = r;
    if (first < col0) col0 = first;
    if (last > col1) col1 = last;
  }
  return row1 < 0 ? null : { row0, col0, row1: row1 + 1, col1: col1 + 1 };
}

/** The pixels of `box` from an H*W array, row by row. @param {Uint8Array} data @param {number} width @param {Box} box */
export function crop(data, width, box) {
  const w = box.col1 - box.col0;
  const out = new Uint8Array((box.row1 - box.row0) * w);
  for (let r = box.row0; r < box.row1; r++) out.set(data.subarray(r * width + box.col0, r * width + box.col1), (r - box.row0) * w);
  return out;
}

/**
 * Save the box of `mask` (and of `verified`) over `baseVersion`.
 * @param {number} scanId
 * @param {{mask:Uint8Array, verified?:Uint8Array, width:number, box:Box, baseVersion:number, tool?:string, activeSeconds?:number}} save
 * @returns {Promise<api.LabelVersion & {merged?: boolean, based_on?: number}>}
 */
export async function savePatch(scanId, save) {
  const { box, width } = save;
  const h = box.row1 - box.row0, w = box.col1 - box.col0;
  const form = new FormData();
  form.append("patch", await encodeGray8(crop(save.mask, width, box), h, w), "patch.png");
  if (save.verified) form.append("verified", await encodeGray8(crop(save.verified, width, box), h, w), "verified.png");
  form.append("row0", String(box.row0));
  form.append("col0", String(box.col0));
  if (save.tool) form.append("tool", save.tool.slice(0, 32));
  if (save.activeSeconds !== undefined) form.append("active_seconds", String(Math.min(86400, Math.round(save.activeSeconds * 10) / 10)));
  return api.json(`/scans/${scanId}/labels`, { method: "PATCH", body: form, headers: { "If-Match": String(save.baseVersion) } });
}
