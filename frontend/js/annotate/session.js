// @ts-check
/**
 * The editing session of one scan's mask: the version it is based on, saving (Ctrl+S and
 * autosave) with If-Match as a compact patch of the changed box (the server merges it onto a newer
 * head and the session then shows that head), the 409 conflict flow for pixels both sides changed
 * (merge theirs-then-mine or reload, never a silent overwrite), the local IndexedDB draft that survives a closed tab, a crash or the server
 * being down, and retries while the server is unreachable.
 */

import * as api from "../api.js";
import { dropDraft, loadDraft, saveDraft } from "../drafts.js";
import { mergeTheirsThenMine, summariseConflict } from "../merge.js";
import { changedBox, PATCH_MAX_SHARE, savePatch } from "./compact.js";

/** @typedef {"clean"|"dirty"|"saving"|"saved"|"offline"|"conflict"|"error"} SaveState */
/**
 * @typedef {Object} Conflict
 * @property {number} theirsVersion
 * @property {Uint8Array} theirs
 * @property {import('../merge.js').ConflictSummary} summary
 */

export class LabelSession {
  /**
   * @param {{scanId:number, user:string, buffer: import('../labelbuffer.js').LabelBuffer,
   *   effort: import('./effort.js').Effort,
   *   onState: (s: SaveState, text: string) => void,
   *   onConflict: (c: Conflict) => void,
   *   onSaved?: (v: api.LabelVersion) => void,
   *   onMerged?: (v: api.LabelVersion) => void,
   *   autosaveMs?: number}} opts
   */
  constructor(opts) {
    this.scanId = opts.scanId;
    this.key = `${opts.user}/${opts.scanId}`;
    this.buffer = opts.buffer;
    this.effort = opts.effort;
    this.onState = opts.onState;
    this.onConflict = opts.onConflict;
    this.onSaved = opts.onSaved || (() => {});
    this.onMerged = opts.onMerged || (() => {});
    this.autosaveMs = opts.autosaveMs ?? 30000;
    /** @type {Uint8Array} mask of baseVersion */
    this.base = new Uint8Array(0);
    this.baseVersion = 0;
    /** @type {Uint8Array} pixels a person set in this session (painted, filled, accepted): verified on save */
    this.touched = new Uint8Array(opts.buffer.height * opts.buffer.width);
    this.editSeq = 0; // bumps on every change of the mask
    this.savedSeq = 0; // editSeq the server has
    this.lastEdit = 0;
    this.saving = false;
    /** @type {Conflict|null} */
    this.conflict = null;
    this._retryMs = 0;
    this._lastSaveAt = 0;
    /** @type {number|undefined} */ this._draftTimer = undefined;
    /** @type {number|undefined} */ this._retryTimer = undefined;
    this._autosave = window.setInterval(() => this._maybeAutosave(), Math.min(this.autosaveMs, 1000));
  }

  get dirty() { return this.editSeq !== this.savedSeq; }

  /** Load the current mask from the server. @returns {Promise<import('../drafts.js').Draft|null>} a draft worth offering */
  async load() {
    const cur = await api.currentLabels(this.scanId);
    if (cur.height !== this.buffer.height || cur.width !== this.buffer.width) {
      throw new Error(`the mask is ${cur.height}×${cur.width}, the scan ${this.buffer.height}×${this.buffer.width}`);
    }
    this.buffer.data.set(cur.mask);
    this.base = Uint8Array.from(cur.mask);
    this.baseVersion = cur.version;
    this.editSeq = this.savedSeq = 0;
    this.onState("clean", this._versionText());
    let draft;
    try { draft = await loadDraft(this.key); } catch { draft = undefined; }
    if (!draft || draft.height !== this.buffer.height || draft.width !== this.buffer.width) return null;
    if (draft.baseVersion === cur.version && equal(draft.mask, cur.mask)) {
      await dropDraft(this.key).catch(() => {});
      return null;
    }
    return draft;
  }

  /** Take a draft back: its edits on top of its base (a stale base ends in the conflict flow on save). @param {import('../drafts.js').Draft} draft */
  restore(draft) {
    this.buffer.data.set(draft.mask);
    for (let i = 0; i < draft.mask.length; i++) this.touched[i] = draft.mask[i] !== draft.base[i] && draft.mask[i] !== 255 ? 1 : 0;
    this.base = Uint8Array.from(draft.base);
    this.baseVersion = draft.baseVersion;
    this.markEdited();
  }

  async discardDraft() { await dropDraft(this.key).catch(() => {}); }

  /** A person set these pixels (not erased ones): they count as verified. @param {import('../labelbuffer.js').Change} ch */
  touch(ch) {
    for (let k = 0; k < ch.index.length; k++) this.touched[ch.index[k]] = ch.after[k] === 255 ? 0 : 1;
  }

  /** The server's verified mask with this session's touched pixels on top. */
  async _verified() {
    const v = await api.currentVerified(this.scanId);
    for (let i = 0; i < v.length; i++) if (this.touched[i]) v[i] = 1;
    return v;
  }

  /** The mask changed (a stroke, undo, redo, merge). */
  markEdited() {
    this.editSeq++;
    this.lastEdit = performance.now();
    if (!this.saving && !this.conflict) this.onState("dirty", "unsaved changes");
    clearTimeout(this._draftTimer);
    this._draftTimer = window.setTimeout(() => this.writeDraft(), 400);
  }

  async writeDraft() {
    if (!this.dirty) return;
    try {
      await saveDraft({
        scanId: this.key, baseVersion: this.baseVersion, base: this.base, mask: Uint8Array.from(this.buffer.data),
        height: this.buffer.height, width: this.buffer.width, savedAt: Date.now(),
      });
    } catch { /* private mode or quota: the server copy is all we have */ }
  }

  _maybeAutosave() {
    if (!this.dirty || this.saving || this.conflict || this._retryTimer !== undefined) return;
    if (performance.now() - this.lastEdit < Math.min(1500, this.autosaveMs)) return;
    if (performance.now() - this._lastSaveAt < this.autosaveMs) return;
    this.save();
  }

  /** Save now (Ctrl+S, autosave, retry). @returns {Promise<boolean>} whether the server has the mask now */
  async save() {
    if (this.conflict) { this.onConflict(this.conflict); return false; }
    if (this.saving) return false;
    if (!this.dirty) { this.onState("saved", this._versionText()); return true; }
    clearTimeout(this._retryTimer);
    this._retryTimer = undefined;
    this.saving = true;
    this._lastSaveAt = performance.now();
    const seq = this.editSeq;
    const snapshot = Uint8Array.from(this.buffer.data);
    const effort = this.effort.peek();
    this.onState("saving", "saving…");
    try {
      const verified = await this._verified();
      const { height, width } = this.buffer;
      const box = changedBox(this.base, snapshot, height, width);
      const small = box && (box.row1 - box.row0) * (box.col1 - box.col0) <= PATCH_MAX_SHARE * height * width;
      const common = { mask: snapshot, verified, baseVersion: this.baseVersion, tool: effort.tool, activeSeconds: effort.activeSeconds };
      /** @type {api.LabelVersion & {merged?: boolean}} */
      const row = box && small
        ? await savePatch(this.scanId, { ...common, width, box })
        : await api.saveLabels(this.scanId, { ...common, height, width });
      this.effort.reset();
      this.base = snapshot;
      if (row.merged) await this._takeMerged(snapshot, row);
      this.baseVersion = row.version;
      this.savedSeq = seq;
      this._retryMs = 0;
      if (this.dirty) { this.onState("dirty", "unsaved changes"); this.writeDraft(); }
      else { await dropDraft(this.key).catch(() => {}); this.onState("saved", this._versionText()); }
      this.onSaved(row);
      return true;
    } catch (e) {
      if (e instanceof api.ApiError && e.status === 409) {
        await this._enterConflict();
      } else if (e instanceof api.OfflineError) {
        await this.writeDraft();
        this._retryMs = Math.min(15000, this._retryMs ? this._retryMs * 2 : 1000);
        this.onState("offline", `server unreachable: kept as a local draft, retrying in ${Math.round(this._retryMs / 1000)} s`);
        this._retryTimer = window.setTimeout(() => { this._retryTimer = undefined; this.save(); }, this._retryMs);
      } else {
        await this.writeDraft();
        this.onState("error", `not saved: ${e instanceof Error ? e.message : e}`);
      }
      return false;
    } finally {
      this.saving = false;
    }
  }

  /**
   * The server laid this save onto a newer head: fetch that version and keep the edits made
   * since `snapshot` on top of it, so the canvas shows the others' work and the next save's base
   * is what the server has. @param {Uint8Array} snapshot @param {api.LabelVersion} row
   */
  async _takeMerged(snapshot, row) {
    const theirs = await api.versionMask(this.scanId, row.version);
    this.buffer.data.set(mergeTheirsThenMine(snapshot, this.buffer.data, theirs));
    this.base = theirs;
    this.onMerged(row);
  }

  async _enterConflict() {
    const theirs = await api.currentLabels(this.scanId);
    await this.writeDraft();
    this.conflict = {
      theirsVersion: theirs.version,
      theirs: theirs.mask,
      summary: summariseConflict(this.base, this.buffer.data, theirs.mask),
    };
    this.onState("conflict", `v${theirs.version} was saved meanwhile: merge or reload`);
    this.onConflict(this.conflict);
  }

  /** Resolve the conflict: their version, then every pixel I changed; then save it. */
  async mergeConflict() {
    const c = this.conflict;
    if (!c) return false;
    const merged = mergeTheirsThenMine(this.base, this.buffer.data, c.theirs);
    this.buffer.data.set(merged);
    this.base = Uint8Array.from(c.theirs);
    this.baseVersion = c.theirsVersion;
    this.conflict = null;
    this.markEdited();
    return this.save();
  }

  /** Resolve the conflict by taking their version and dropping my changes. */
  async reloadTheirs() {
    const c = this.conflict;
    if (!c) return;
    this.buffer.data.set(c.theirs);
    this.base = Uint8Array.from(c.theirs);
    this.baseVersion = c.theirsVersion;
    this.conflict = null;
    this.editSeq = this.savedSeq = 0;
    await dropDraft(this.key).catch(() => {});
    this.onState("saved", this._versionText());
  }

  _versionText() { return this.baseVersion ? `saved · v${this.baseVersion}` : "no labels saved yet"; }

  /** Keep a draft of unsaved work; stop timers. */
  close() {
    clearInterval(this._autosave);
    clearTimeout(this._retryTimer);
    clearTimeout(this._draftTimer);
    if (this.dirty) this.writeDraft();
  }
}

/** @param {Uint8Array} a @param {Uint8Array} b */
function equal(a, b) {
  if (a.length !== b.length) return false;
  for (let i = 0; i < a.length; i++) if (a[i] !== b[i]) return false;
  return true;
}
