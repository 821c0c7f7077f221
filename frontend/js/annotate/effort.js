// @ts-check
/**
 * Annotation effort: pixels changed per tool and active time (time between interactions, gaps
 * longer than IDLE_MS not counted: a coffee break is not labelling). Sent to the server with each
 * save (the save's `tool` and `active_seconds` fields become an annotation event).
 */

const IDLE_MS = 5000;

export class Effort {
  constructor(now = () => performance.now()) {
    this._now = now;
    /** @type {Map<string, number>} pixels changed per tool since the last flush */
    this.pixels = new Map();
    this.activeMs = 0;
    this._last = -Infinity;
  }

  /** Any interaction (pointer, key) while editing. */
  touch() {
    const t = this._now();
    const gap = t - this._last;
    if (gap > 0 && gap < IDLE_MS) this.activeMs += gap;
    this._last = t;
  }

  /** @param {string} tool @param {number} n pixels changed */
  record(tool, n) {
    this.touch();
    this.pixels.set(tool, (this.pixels.get(tool) || 0) + n);
  }

  /** @returns {{tool: string, activeSeconds: number, pixels: number}} what happened since the last flush */
  peek() {
    const tools = [...this.pixels.entries()].sort((a, b) => b[1] - a[1]).map(([t]) => t);
    let pixels = 0;
    for (const n of this.pixels.values()) pixels += n;
    return { tool: (tools.join(",") || "none").slice(0, 32), activeSeconds: this.activeMs / 1000, pixels };
  }

  /** Forget what was sent. */
  reset() {
    this.pixels.clear();
    this.activeMs = 0;
  }
}
