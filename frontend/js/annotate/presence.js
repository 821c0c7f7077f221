// @ts-check
/**
 * Presence in the annotate view: a heartbeat every few seconds says this scan is open here (and
 * whether I painted lately), and one goes at once when I start painting. Who else has it open
 * comes from the server's presence event stream, so someone starting to paint shows within about
 * a second; while the stream is down, from the heartbeats' answers. Shown in the toolbar ("also
 * here: bob (painting), cora"), so people see each other before their edits meet. The view names
 * itself in its heartbeats and its leave, so a heartbeat still on its way when I leave cannot
 * bring me back.
 */

import * as api from "../api.js";
import { h } from "../dom.js";
import { streamEvents } from "../sse.js";

/** @typedef {{user_id:number, user:string, painting:boolean, seen_s:number}} Present */

const PAINTING_S = 15;  // the server's PAINTING_S: an edit this recent shows me as painting
const RETRY_MS = 10000;  // a stream that failed or ended is opened again after this long
const LEAVE_TRIES = 3;  // a leave that failed is sent again, after 0.5, 1 and 2 s

/** A random id for one open view (crypto.randomUUID needs a secure context; this does not). */
function viewId() {
  const bytes = crypto.getRandomValues(new Uint8Array(12));
  return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}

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
  const view = viewId();
  const abort = new AbortController();
  let stopped = false;
  let streaming = false;  // the stream is up: it, not the heartbeats' answers, says who is here
  let toldPainting = false;  // what my last heartbeat told (or is telling) the server
  let retry = 0;

  function beat() {
    if (stopped) return;
    const t = lastEdit();
    const ago = t ? (performance.now() - t) / 1000 : null;
    toldPainting = ago !== null && ago <= PAINTING_S;  // now: a stroke's edits send one beat
    (async () => {
      try {
        /** @type {Present[]} */
        const others = await api.json(url, { method: "PUT", json: { painted_s_ago: ago, view } });
        if (!streaming && !stopped) show(others);
      } catch {  // offline or signed out: presence is advisory, the next beat tries again
        toldPainting = false;
      }
    })();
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

  /** Tell the server I left; a refused or lost DELETE is sent again (else I linger 30 s). @param {number} tries */
  function leave(tries) {
    api.request(`${url}?view=${view}`, { method: "DELETE", keepalive: true }).catch((e) => {
      const gone = e instanceof api.ApiError && e.status < 500;  // signed out, or no such scan
      if (!gone && tries < LEAVE_TRIES) window.setTimeout(() => leave(tries + 1), 500 * 2 ** tries);
    });
  }

  const timer = window.setInterval(beat, everyMs);
  window.setTimeout(beat, 0);  // after the caller finished setting up (lastEdit may read it)
  listen();
  return {
    el,
    edited: () => { if (!toldPainting) beat(); },
    stop: () => {
      if (stopped) return;  // the tab closed (pagehide), then the view unmounted
      stopped = true;
      clearInterval(timer);
      clearTimeout(retry);
      abort.abort();
      leave(0);
    },
  };
}
