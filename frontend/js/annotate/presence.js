// @ts-check
/**
 * Presence in the annotate view: a heartbeat every few seconds says this scan is open here (and
 * whether I painted lately), and one goes at once when I start painting. Who else has it open
 * comes from the server's presence event stream, so someone starting to paint shows within about
 * a second; while the stream is down, from the heartbeats' answers. Shown in the toolbar ("also
 * here: bob (painting), cora"), so people see each other before their edits meet.
 */

import * as api from "../api.js";
import { h } from "../dom.js";
import { streamEvents } from "../sse.js";

/** @typedef {{user_id:number, user:string, painting:boolean, seen_s:number}} Present */

const PAINTING_S = 15;  // the server's PAINTING_S: an edit this recent shows me as painting
const RETRY_MS = 10000;  // a stream that failed or ended is opened again after this long

/**
 * Start the heartbeats and the stream of `scanId`; `lastEdit` is the time (performance.now()) of
 * the last edit, 0 for none. Returns the element to show, `edited` (call after each edit: the
 * first one after not painting beats at once) and `stop` (also tells the server I left).
 * @param {number} scanId @param {() => number} lastEdit @param {number} [everyMs]
 * @returns {{el: HTMLElement, edited: () => void, stop: () => void}}
 */
export function startPresence(scanId, lastEdit, everyMs = 5000) {
  const el = h("span", { id: "presence", class: "presence muted small", role: "status", hidden: true });
  const url = `/scans/${scanId}/presence`;
  const abort = new AbortController();
  let stopped = false;
  let streaming = false;  // the stream is up: it, not the heartbeats' answers, says who is here
  let toldPainting = false;  // what my last heartbeat told the server
  let retry = 0;
  /** @type {Promise<void> | null} */
  let inflight = null;  // a heartbeat on its way: one landing after my DELETE would bring me back

  function beat() {
    if (stopped) return;
    const t = lastEdit();
    const ago = t ? (performance.now() - t) / 1000 : null;
    const sent = (async () => {
      try {
        /** @type {Present[]} */
        const others = await api.json(url, { method: "PUT", json: { painted_s_ago: ago } });
        toldPainting = ago !== null && ago <= PAINTING_S;
        if (!streaming && !stopped) show(others);
      } catch { /* offline or signed out: presence is advisory, the next beat tries again */ }
    })();
    inflight = sent;
    sent.finally(() => { if (inflight === sent) inflight = null; });
  }

  function listen() {
    if (stopped) return;
    streamEvents(`${api.API}${url}/events`, api.authHeaders(), (msg) => {
      if (msg.event !== "presence") return;
      try { show(JSON.parse(msg.data)); streaming = true; } catch { /* malformed: wait for the next */ }
    }, abort.signal).catch(() => { /* refused, dropped or aborted */ }).finally(() => {
      streaming = false;
      if (stopped) return;
      beat();  // its answer stands in until the stream is back
      retry = window.setTimeout(listen, RETRY_MS);
    });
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
  listen();
  return {
    el,
    edited: () => { if (!toldPainting) beat(); },
    stop: () => {
      stopped = true;
      clearInterval(timer);
      clearTimeout(retry);
      abort.abort();
      const leave = () => api.request(url, { method: "DELETE", keepalive: true }).catch(() => {});
      leave();
      if (inflight) inflight.finally(leave);  // that heartbeat may land after the first DELETE
    },
  };
}
