// @ts-check
/**
 * Side panels of the annotate view that ask the user something: the 409 conflict (what changed,
 * a diff overlay, merge theirs-then-mine or reload theirs), and a local draft found on return.
 */

import { h } from "../dom.js";

/**
 * @param {HTMLElement} holder
 * @param {import('./session.js').Conflict} c
 * @param {number} baseVersion
 * @param {{merge: () => void, reload: () => void, toggleDiff: () => void}} on
 */
export function showConflict(holder, c, baseVersion, on) {
  const s = c.summary;
  holder.replaceChildren(
    h("h3", {}, "Someone saved first"),
    h("p", {}, `Version ${c.theirsVersion} was saved after the version you started from (v${baseVersion}).`),
    h("ul", { class: "conflict-counts" },
      h("li", {}, h("i", { class: "sw theirs" }), h("b", { id: "conflict-theirs" }, s.theirs.toLocaleString()), " pixels changed by them"),
      h("li", {}, h("i", { class: "sw mine" }), h("b", { id: "conflict-mine" }, s.mine.toLocaleString()), " pixels changed by you"),
      h("li", {}, h("i", { class: "sw both" }), h("b", { id: "conflict-overlap" }, s.overlap.toLocaleString()), " changed by both, differently (yours win on merge)")),
    h("div", { class: "buttons" },
      h("button", { id: "conflict-merge", class: "primary", onclick: on.merge, title: "Their version, then every pixel you changed on top; saved as a new version" }, "Merge: theirs, then mine"),
      h("button", { id: "conflict-reload", onclick: on.reload, title: "Drop your changes and load their version" }, "Reload theirs"),
      h("button", { id: "conflict-diff", class: "ghost", onclick: on.toggleDiff, title: "Show / hide the diff overlay (D)" }, "Diff overlay (D)")),
  );
  holder.hidden = false;
}

/**
 * @param {HTMLElement} holder
 * @param {import('../drafts.js').Draft} draft
 * @param {number} serverVersion
 * @param {{restore: () => void, discard: () => void}} on
 */
export function offerDraft(holder, draft, serverVersion, on) {
  const when = new Date(draft.savedAt).toLocaleString();
  const stale = draft.baseVersion !== serverVersion;
  holder.replaceChildren(...[
    h("h3", {}, "Unsaved work found"),
    h("p", {}, `A local draft from ${when}, based on ${draft.baseVersion ? `v${draft.baseVersion}` : "no saved version"}.`),
    stale ? h("p", { class: "warn" }, `The server has v${serverVersion} now: restoring leads to a merge when you save.`) : null,
    h("div", { class: "buttons" },
      h("button", { id: "draft-restore", class: "primary", onclick: on.restore }, "Restore draft"),
      h("button", { id: "draft-discard", onclick: on.discard }, "Discard")),
  ].filter((x) => x !== null));
  holder.hidden = false;
}
