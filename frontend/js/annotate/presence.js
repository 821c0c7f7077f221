// @ts-check
/**
 * Presence in the annotate view: a heartbeat every few seconds says this scan is open here (and
 * whether I painted lately); the answer lists the others who have it open, shown in the toolbar
 * ("also here: bob painting, cora"), so people see each other before their edits meet.
 */

import * as api from "../api.js";
import { h } from "../dom.js";

/** @typedef {{user_id:number, user:string, painting:boolean, seen_s:number}} Present */

/**
 * Start the heartbeats of `scanId`; `lastEdit` is the time (performance.now()) of the last edit,
 * 0 for none. Returns the element to show and `stop` (also tells the server I left).
 * @param {number} scanId @param {() => number} lastEdit @param {number} [everyMs]
 * @returns {{el: HTMLElement, stop: () => void}}
 */
export function startPresence(scanId, lastEdit, everyMs = 5000) {
  const el = h("span", { id: "presence", class: "presence muted small", role: "status", hidden: true });
  const url = `/scans/${scanId}/presence`;
  let stopped = false;

  async function beat() {
    if (stopped) return;
    const t = lastEdit();
    try {
      /** @type {Present[]} */
      const others = await api.json(url, { method: "PUT", json: { painted_s_ago: t ? (performance.now() - t) / 1000 : null } });
      show(others);
    } catch { /* offline or signed out: presence is advisory, the next beat tries again */ }
  }

  /** @param {Present[]} others */
  function show(others) {
    el.hidden = others.length === 0;
    el.replaceChildren(others.length ? "also here: " : "", ...others.flatMap((p, k) => [
      k ? ", " : "",
      h("span", { class: p.painting ? "who painting" : "who", "data-user": p.user }, p.painting ? `${p.user} (painting)` : p.user),
    ]));
  }

  const timer = window.setInterval(beat, everyMs);
  window.setTimeout(beat, 0);  // after the caller finished setting up (lastEdit may read it)
  return {
    el,
    stop: () => {
      stopped = true;
      clearInterval(timer);
      api.request(url, { method: "DELETE", keepalive: true }).catch(() => {});
    },
  };
}
