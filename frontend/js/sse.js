// @ts-check
/**
 * Server-sent events over fetch streaming. EventSource cannot send an Authorization header, and a
 * token in the query string ends up in logs, so the stream is read with fetch and parsed here
 * (the text/event-stream format: "event:", "data:", "id:" lines, a blank line ends an event).
 */

/** @typedef {{event: string, data: string, id: string}} SseMessage */

/**
 * Split a growing text buffer into complete events.
 * @param {string} buffer text received so far (not yet parsed)
 * @returns {{events: SseMessage[], rest: string}}
 */
export function parseSse(buffer) {
  /** @type {SseMessage[]} */
  const events = [];
  const blocks = buffer.replace(/\r\n?/g, "\n").split("\n\n");
  const rest = blocks.pop() ?? "";
  for (const block of blocks) {
    let event = "message", id = "";
    /** @type {string[]} */
    const data = [];
    for (const line of block.split("\n")) {
      if (!line || line.startsWith(":")) continue;
      const colon = line.indexOf(":");
      const field = colon < 0 ? line : line.slice(0, colon);
      const value = colon < 0 ? "" : line.slice(colon + 1).replace(/^ /, "");
      if (field === "event") event = value;
      else if (field === "data") data.push(value);
      else if (field === "id") id = value;
    }
    if (data.length) events.push({ event, data: data.join("\n"), id });
  }
  return { events, rest };
}

/**
 * Read an event stream until it ends or `signal` aborts.
 * @param {string} url
 * @param {Record<string, string>} headers e.g. Authorization
 * @param {(msg: SseMessage) => void} onMessage
 * @param {AbortSignal} [signal]
 * @returns {Promise<void>} resolves when the server closes the stream
 */
export async function streamEvents(url, headers, onMessage, signal) {
  const res = await fetch(url, { headers: { Accept: "text/event-stream", ...headers }, signal, cache: "no-store" });
  if (!res.ok || !res.body) throw new Error(`event stream ${url}: HTTP ${res.status}`);
  const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buffer += value;
    const { events, rest } = parseSse(buffer);
    buffer = rest;
    for (const e of events) onMessage(e);
  }
  const { events } = parseSse(buffer + "\n\n");
  for (const e of events) onMessage(e);
}
