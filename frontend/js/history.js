// @ts-check
/**
 * Undo/redo per stroke. A stroke is every Change made between begin() and end() (one pointer drag),
 * merged into one Change so Ctrl+Z undoes the whole stroke. Tool and class state live elsewhere and
 * are untouched by undo, as an image editor does it.
 */

/** @typedef {import('./labelbuffer.js').Change} Change */

/**
 * Merge consecutive changes of one stroke: the first `before` and the last `after` of each pixel.
 * @param {Change[]} parts
 * @returns {Change|null}
 */
export function mergeChanges(parts) {
  if (!parts.length) return null;
  if (parts.length === 1) return parts[0];
  /** @type {Map<number, [number, number]>} */
  const px = new Map();
  let r0 = Infinity, r1 = -1, c0 = Infinity, c1 = -1;
  for (const ch of parts) {
    for (let k = 0; k < ch.index.length; k++) {
      const i = ch.index[k];
      const prev = px.get(i);
      px.set(i, [prev ? prev[0] : ch.before[k], ch.after[k]]);
    }
    r0 = Math.min(r0, ch.rect.r0); r1 = Math.max(r1, ch.rect.r1);
    c0 = Math.min(c0, ch.rect.c0); c1 = Math.max(c1, ch.rect.c1);
  }
  const keep = [...px.entries()].filter(([, v]) => v[0] !== v[1]);
  const index = Uint32Array.from(keep.map(([i]) => i));
  const before = Uint8Array.from(keep.map(([, v]) => v[0]));
  const after = Uint8Array.from(keep.map(([, v]) => v[1]));
  return { index, before, after, rect: { r0, r1, c0, c1 }, tool: parts[0].tool };
}

export class History {
  /** @param {number} [limit] strokes kept for undo */
  constructor(limit = 200) {
    this.limit = limit;
    /** @type {Change[]} */ this.undoStack = [];
    /** @type {Change[]} */ this.redoStack = [];
    /** @type {Change[]|null} */ this._open = null;
  }

  begin() { this._open = []; }

  /** @param {Change|null} ch */
  add(ch) {
    if (!ch) return;
    if (this._open) this._open.push(ch);
    else this._commit(ch);
  }

  /** Close the stroke. @returns {Change|null} the merged stroke */
  end() {
    const merged = mergeChanges(this._open || []);
    this._open = null;
    if (merged && merged.index.length) this._commit(merged);
    return merged;
  }

  /** @param {Change} ch */
  _commit(ch) {
    this.undoStack.push(ch);
    if (this.undoStack.length > this.limit) this.undoStack.shift();
    this.redoStack.length = 0;
  }

  /** @returns {Change|undefined} the stroke to revert */
  undo() {
    const ch = this.undoStack.pop();
    if (ch) this.redoStack.push(ch);
    return ch;
  }

  /** @returns {Change|undefined} the stroke to replay */
  redo() {
    const ch = this.redoStack.pop();
    if (ch) this.undoStack.push(ch);
    return ch;
  }

  clear() { this.undoStack.length = 0; this.redoStack.length = 0; this._open = null; }
}
