// @ts-check
/**
 * The label history of a scan in the annotate view: every version with its author, time, tool
 * and pixels changed; show one as an overlay of the pixels where it differs from the canvas; and
 * revert to it (a new version with its content: history is never rewritten).
 */

import * as api from "../api.js";
import { h, toast, errorText } from "../dom.js";

/**
 * @typedef {api.LabelVersion & {author?: string|null, tool?: string|null, pixels_changed?: number|null}} VersionRow
 * @typedef {Object} HistoryHooks
 * @property {() => number} version the version the canvas is based on
 * @property {() => boolean} dirty unsaved edits on the canvas (a revert would drop them)
 * @property {(mask: Uint8Array, version: number) => void} show draw `mask` where it differs from the canvas
 * @property {() => void} hide remove that overlay
 * @property {(row: api.LabelVersion) => Promise<void>} reverted a revert was saved as `row`: reload
 */

/**
 * Fill `box` (a panel) with the history of `scanId`; it loads when opened and after each save.
 * @param {HTMLDetailsElement} box @param {number} scanId @param {HistoryHooks} hooks
 * @returns {{refresh: () => Promise<void>}}
 */
export function mountHistory(box, scanId, hooks) {
  const list = h("ol", { id: "history-list", class: "history" });
  box.id = "history-panel";
  box.append(h("summary", {}, h("h3", {}, "History")), list);
  let shown = 0;

  async function refresh() {
    if (!box.open) return;
    /** @type {VersionRow[]} */
    let rows;
    try { rows = await api.labelVersions(scanId); } catch (e) { list.replaceChildren(h("li", { class: "error" }, errorText(e))); return; }
    if (!rows.length) { list.replaceChildren(h("li", { class: "muted" }, "No version saved yet.")); return; }
    list.replaceChildren(...rows.map((row) => item(row)));
  }

  /** @param {VersionRow} row */
  function item(row) {
    const when = new Date(row.created_at).toLocaleString();
    const what = [row.author || (row.author_id ? `user ${row.author_id}` : "—"), when, row.tool || row.source,
      row.pixels_changed !== null && row.pixels_changed !== undefined ? `${row.pixels_changed.toLocaleString()} px` : null]
      .filter(Boolean).join(" · ");
    const current = row.version === hooks.version();
    const showBtn = h("button", { class: "small", "data-show": row.version, title: "Show where this version differs from the canvas",
      onclick: () => toggle(row.version, showBtn) }, shown === row.version ? "Hide" : "Show");
    const revertBtn = current ? null : h("button", { class: "small", "data-revert": row.version, title: "Save this version's content as a new version",
      onclick: () => revert(row.version) }, "Revert");
    return h("li", { "data-version": row.version, class: current ? "current" : "" },
      h("strong", {}, `v${row.version}`), " ", h("span", { class: "muted small" }, what),
      row.message ? h("div", { class: "small" }, row.message) : null,
      h("div", { class: "actions" }, showBtn, revertBtn));
  }

  /** @param {number} version @param {HTMLElement} btn */
  async function toggle(version, btn) {
    if (shown === version) { shown = 0; hooks.hide(); btn.textContent = "Show"; return; }
    try {
      hooks.show(await api.versionMask(scanId, version), version);
      shown = version;
      for (const b of list.querySelectorAll("button[data-show]")) b.textContent = Number(/** @type {HTMLElement} */ (b).dataset.show) === version ? "Hide" : "Show";
    } catch (e) { toast(errorText(e), "error"); }
  }

  /** @param {number} version */
  async function revert(version) {
    if (hooks.dirty() && !window.confirm("Revert drops the unsaved changes on the canvas. Go on?")) return;
    try {
      /** @type {api.LabelVersion} */
      const row = await api.json(`/scans/${scanId}/labels/revert`, {
        method: "POST", json: { to_version: version }, headers: { "If-Match": String(hooks.version()) },
      });
      shown = 0;
      hooks.hide();
      await hooks.reverted(row);
      toast(`Reverted to v${version}: saved as v${row.version}`);
      await refresh();
    } catch (e) { toast(errorText(e), "error"); }
  }

  box.addEventListener("toggle", () => { if (box.open) refresh(); });
  return { refresh };
}
