// @ts-check
/**
 * The review item that opened the annotate view (`#/scan/{id}?review={item}&r0=…&c0=…&r1=…&c1=…`):
 * its region from the address, and the panel that saves the corrections and marks the item
 * corrected with the version they were saved as.
 */

import * as api from "../api.js";
import { h, toast, errorText } from "../dom.js";

/** The region of the address (r0, c0, r1, c1), or null. @param {URLSearchParams} q @returns {api.Region|null} */
export function regionFromQuery(q) {
  const v = ["r0", "c0", "r1", "c1"].map((k) => Number(q.get(k)));
  if (v.some((x) => !Number.isFinite(x)) || !q.has("r0")) return null;
  return { row0: v[0], col0: v[1], row1: v[2], col1: v[3] };
}

/**
 * Fill `box` with review item `itemId`'s panel: "Mark corrected" saves first and leaves the item
 * open when the save did not go through; done, it goes back to the project's queue.
 * @param {HTMLElement} box @param {string} itemId as in the address @param {number} projectId
 * @param {import('./session.js').LabelSession} session
 */
export function mountReviewItem(box, itemId, projectId, session) {
  async function done() {
    if (!(await session.save()) && session.dirty) { toast("Save did not go through: the item stays open", "error"); return; }
    try {
      await api.resolveReview(Number(itemId), { resolution: "corrected", label_version: session.baseVersion || null });
      toast("Review item marked corrected");
      location.hash = `#/review/${projectId}`;
    } catch (e) { toast(errorText(e), "error"); }
  }
  box.append(h("h3", {}, `Review item #${itemId}`),
    h("p", { class: "muted" }, "Correct the region, then mark it done (saves first)."),
    h("button", { id: "review-done", class: "primary", onclick: done }, "Mark corrected"));
}
