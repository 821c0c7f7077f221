// @ts-check
/**
 * Conflict resolution of label masks (H*W uint8 class ids). When a save is refused because someone
 * saved a newer version first, the three masks are: `base` (the version my edits started from),
 * `mine` (what I have now) and `theirs` (the server's newest). Merge is "theirs, then mine": start
 * from their version and apply every pixel I changed since base. Nothing is silently overwritten:
 * the overlap (pixels both sides changed, to different values) is counted and shown first.
 */

/**
 * @typedef {Object} ConflictSummary
 * @property {number} theirs   pixels their version changed relative to my base
 * @property {number} mine     pixels I changed relative to my base
 * @property {number} overlap  pixels both changed, to different values (mine wins on merge)
 * @property {Uint8Array} diff H*W: 0 same, 1 only they changed, 2 only I changed, 3 both (differently)
 */

/**
 * @param {Uint8Array} base @param {Uint8Array} mine @param {Uint8Array} theirs
 * @returns {ConflictSummary}
 */
export function summariseConflict(base, mine, theirs) {
  const n = base.length;
  if (mine.length !== n || theirs.length !== n) throw new Error("masks of different sizes");
  const diff = new Uint8Array(n);
  let t = 0, m = 0, both = 0;
  for (let i = 0; i < n; i++) {
    const b = base[i];
    const tc = theirs[i] !== b, mc = mine[i] !== b;
    if (tc) t++;
    if (mc) m++;
    if (tc && mc) {
      if (theirs[i] !== mine[i]) { both++; diff[i] = 3; }
      else diff[i] = 1;
    } else if (tc) diff[i] = 1;
    else if (mc) diff[i] = 2;
  }
  return { theirs: t, mine: m, overlap: both, diff };
}

/**
 * Theirs, then mine: a new mask equal to `theirs` except where `mine` differs from `base`.
 * @param {Uint8Array} base @param {Uint8Array} mine @param {Uint8Array} theirs
 * @returns {Uint8Array}
 */
export function mergeTheirsThenMine(base, mine, theirs) {
  const out = Uint8Array.from(theirs);
  for (let i = 0; i < base.length; i++) if (mine[i] !== base[i]) out[i] = mine[i];
  return out;
}

/** Colours of the diff overlay, packed little-endian RGBA (index = diff code). */
export const DIFF_PALETTE = (() => {
  const pal = new Uint32Array(256);
  pal[1] = 0xe0ff00ff; // theirs: magenta
  pal[2] = 0xe0ffc800; // mine: cyan-blue
  pal[3] = 0xf000ffff; // both: yellow
  return pal;
})();
