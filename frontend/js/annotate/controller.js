// @ts-check
/**
 * The annotate view's controller: the state of one open scan (mask, undo history, effort, the
 * painter's tool and class, the viewport, the layers and overlays, the save session) and what the
 * view's controls and keys do with it. The view builds it, appends `dom.root`, awaits `load()`,
 * wires the events and calls `start()`; `close()` stops every timer, poll and listener it began.
 */

import * as api from "../api.js";
import { toast, errorText } from "../dom.js";
import { History } from "../history.js";
import { LabelBuffer, UNLABELLED } from "../labelbuffer.js";
import { Renderer, makeCanvas, packPalette } from "../renderer.js";
import { Viewport } from "../viewport.js";
import { DIFF_PALETTE } from "../merge.js";
import { Painter, FILL_MODES } from "./tools.js";
import { LabelSession } from "./session.js";
import { Effort } from "./effort.js";
import { Minimap } from "./minimap.js";
import { showConflict, offerDraft } from "./panels.js";
import { attachCanvas } from "./canvas.js";
import { mountGuideline } from "./guideline.js";
import { linkViewer } from "./link.js";
import { mountHistory } from "./history.js";
import { startPresence } from "./presence.js";
import { buildLayout } from "./layout.js";
import { OVERLAYS, Overlays } from "./overlays.js";
import { annotateShortcuts } from "./shortcuts.js";
import { mountReviewItem, regionFromQuery } from "./reviewitem.js";
import { automationHooks } from "./hooks.js";

const CB_KEY = "spherelabel.colourblind";

/**
 * @typedef {Object} ScanContext what the view fetched before building the controller
 * @property {api.Scan} scan a ready scan (height and width set)
 * @property {api.Project} project
 * @property {import('./layers.js').ScanLayers} layers
 * @property {{id: number, name: string, role: string}} user
 * @property {api.Member[]} members
 * @property {URLSearchParams} query review=, r0/c0/r1/c1=, autosave=, presence=
 */

export class AnnotateController {
  /** @param {ScanContext} c */
  constructor(c) {
    const { scan, project, layers, query } = c;
    this.scan = scan;
    this.project = project;
    this.layers = layers;
    const H = layers.height, W = layers.width;
    this.H = H;
    this.W = W;
    this.classes = project.classes;
    /** @type {api.ClassInfo[]} the paintable classes (void left out), in palette order */
    this.palette = this.classes.filter((k) => k.id !== project.void);
    /** the mask being edited (H×W, row-major, 255 = unlabelled) */
    this.buffer = new LabelBuffer(H, W);
    this.history = new History();
    this.effort = new Effort();
    this.painter = new Painter(this.buffer, layers);
    this.classKey = `spherelabel.class.${project.id}`;  // the chosen class survives a reload
    const kept = localStorage.getItem(this.classKey);
    this.painter.classId = this.palette.find((k) => kept !== null && k.id === Number(kept))?.id ?? (this.palette[0] ? this.palette[0].id : 0);
    this.vp = new Viewport(H, W);
    this.reviewId = query.get("review");
    /** @type {api.Region|null} the region in the address (the review item's that opened the view) */
    this.region = regionFromQuery(query);

    // heartbeats and a stream: who else has this scan open, and is painting (the session knows my last edit)
    this.presence = startPresence(scan.id, () => this.session.lastEdit,
      Number(query.get("presence") || localStorage.getItem("spherelabel.presenceMs") || 5000));
    this.dom = buildLayout({
      scan, projectId: project.id, palette: this.palette, bases: layers.bases, painter: this.painter,
      review: Boolean(this.reviewId), cividis: localStorage.getItem(CB_KEY) === "1", presence: this.presence.el,
    });
    mountGuideline(this.dom.guidelineBox, project.id, { role: api.projectRole(c.user, c.members) || "" })  // the role in this project
      .catch((e) => toast(`Guideline: ${errorText(e)}`, "error"));

    this.renderer = new Renderer(this.dom.screen, H, W);
    this.baseLayer = { canvas: /** @type {ImageBitmap|HTMLCanvasElement} */ (makeCanvas(1, 1)), opacity: 1, visible: true };
    this.renderer.setLayer("base", this.baseLayer);
    this.labelPalette = packPalette(this.classes);  // a hidden class is transparent in it (classview)
    this.overlays = new Overlays({ renderer: this.renderer, vp: this.vp, layers, labels: this.buffer.data, palette: this.labelPalette });
    this.dom.overlayList.append(...this.overlays.rows);

    this.session = new LabelSession({
      scanId: scan.id, user: c.user.name, buffer: this.buffer, effort: this.effort,
      autosaveMs: Number(query.get("autosave") || localStorage.getItem("spherelabel.autosaveMs") || 30000),
      onState: (state, text) => this.showSaveState(state, text),
      onConflict: (conflict) => this.showConflict(conflict),
      onSaved: (row) => { if (this.reviewId) this.dom.reviewBox.dataset.version = String(row.version); this.historyPanel.refresh(); },
      onMerged: (row) => this.takeMerged(row),
    });
    this.historyPanel = mountHistory(this.dom.historyBox, scan.id, {
      version: () => this.session.baseVersion,
      dirty: () => this.session.dirty,
      show: (mask) => this.showVersion(mask),
      hide: () => this.overlays.hideDiff(this.session.conflict !== null),
      reverted: async () => { await this.session.load(); this.afterReplace(); },
    });
    this.minimap = new Minimap(this.dom.minimapCanvas, this.vp, () => ({ width: this.dom.screen.width, height: this.dom.screen.height }),
      () => { this.renderer.request(this.vp); this.drawOverlay(); });
    /** @type {ReturnType<typeof attachCanvas>|null} pointer and wheel handling, from `load()` on */
    this.canvas = null;
    /** @type {ReturnType<typeof linkViewer>|null} the 3D viewer link, from `start()` on */
    this.link = null;
    /** @type {number|undefined} */
    this._minimapTimer = undefined;
  }

  // -- loading and the first render ------------------------------------------------------------

  /** Fetch the first base map, the mask and the overlay arrays; attach the canvas. @returns {Promise<import('../drafts.js').Draft|null>} a draft to offer */
  async load() {
    const { layers, dom } = this;
    const [bitmap, draft, problems] = await Promise.all([
      layers.bases.length ? layers.base(layers.bases[0].name) : Promise.resolve(null),
      this.session.load(),
      layers.loadArrays(),
    ]);
    if (bitmap) this.baseLayer.canvas = bitmap;
    this.overlays.paintLoaded(dom.cbToggle.checked);
    if (problems.length) toast(`Some layers did not load: ${problems.join("; ")}`, "error");
    this.minimap.sources = [this.baseLayer.canvas, this.overlays.canvas.labels];
    this.renderer.afterDraw = () => this.minimap.draw();
    this.canvas = attachCanvas({
      screen: dom.screen, overlay: dom.overlay, stage: dom.stage, vp: this.vp, renderer: this.renderer,
      painter: this.painter, history: this.history, effort: this.effort, layers, classes: (v) => this.className(v),
      readout: dom.readout, onChange: (ch) => this.changed(ch), onEdited: () => this.edited(), onPick: (v) => this.setClass(v),
    });
    return draft;
  }

  /** The first frame, then the draft offer, the review item and the 3D link. @param {number} t0 when the route began (ms) @param {import('../drafts.js').Draft|null} draft */
  start(t0, draft) {
    const { dom, region } = this;
    this.setTool("brush");
    this.setClass(this.painter.classId);
    dom.undoBtn.disabled = dom.redoBtn.disabled = true;
    this.canvas?.fit(region);
    this.renderer.draw(this.vp);
    this.minimap.update();
    /** @type {any} */ (window).__firstRenderMs = performance.now() - t0;
    /** @type {any} */ (window).__annotate = automationHooks(this);
    dom.screen.focus();

    if (draft) {
      offerDraft(dom.draftPanel, draft, this.session.baseVersion, {
        restore: () => { this.session.restore(draft); dom.draftPanel.hidden = true; this.afterReplace(); },
        discard: async () => { await this.session.discardDraft(); dom.draftPanel.hidden = true; },
      });
    }
    if (this.reviewId && region) {
      this.canvas?.setRegion(region);
      mountReviewItem(dom.reviewBox, this.reviewId, this.project.id, this.session);
    }
    // 2D <-> 3D: regions to the viewer, pixels picked in the viewer centre the canvas
    const { vp, renderer } = this, screen = dom.screen;
    this.link = linkViewer({ scanId: this.scan.id, H: this.H, W: this.W,
      visible: () => { const [r0, c0] = vp.toGrid(0, 0), [r1, c1] = vp.toGrid(screen.width, screen.height); return { row0: r0, col0: c0, row1: r1, col1: c1 }; },
      centre: (r, c) => { vp.centreOn(r, c, screen.width, screen.height); renderer.request(vp); this.drawOverlay(); this.scheduleMinimap(); } });
    dom.viewer.after(this.link.button);
    if (this.reviewId && region) this.link.sendRegion(region, "review");
  }

  /** @param {number} v @returns {string} */
  className(v) { return v === UNLABELLED ? "unlabelled" : (this.classes.find((k) => k.id === v)?.name ?? `class ${v}`); }

  // -- the save session --------------------------------------------------------------------------

  /** @param {import('./session.js').SaveState} state @param {string} text */
  showSaveState(state, text) {
    const { saveState, saveBtn } = this.dom;
    saveState.dataset.state = state;
    saveState.textContent = text;
    saveBtn.disabled = state === "saving";
  }

  /** A 409: the diff overlay and the panel that asks merge or reload. @param {import('./session.js').Conflict} c */
  showConflict(c) {
    this.overlays.showDiff(c.summary.diff, DIFF_PALETTE);
    showConflict(this.dom.conflictPanel, c, this.session.baseVersion, {
      merge: async () => { await this.session.mergeConflict(); this.afterReplace(); },
      reload: async () => { await this.session.reloadTheirs(); this.afterReplace(); },
      toggleDiff: () => this.toggleOverlay("diff"),
    });
  }

  /** The server merged the save onto a newer head and the session took it in. @param {api.LabelVersion} row */
  takeMerged(row) {
    this.overlays.repaintLabels();
    this.renderer.invalidate();
    this.renderer.request(this.vp);
    this.scheduleMinimap();
    toast(`Saved as v${row.version}, merged with the work saved since`);
  }

  /** A history version's classes where it differs from the canvas. @param {Uint8Array} mask H×W */
  showVersion(mask) {
    const ids = new Uint8Array(mask.length).fill(UNLABELLED);
    for (let i = 0; i < mask.length; i++) if (mask[i] !== this.buffer.data[i]) ids[i] = mask[i];
    this.overlays.showDiff(ids, this.labelPalette);
  }

  save() { return this.session.save(); }

  // -- tools, classes, layers --------------------------------------------------------------------

  /** @param {import('./tools.js').ToolId} t */
  setTool(t) {
    this.painter.tool = t;
    this.canvas?.cancelShape();
    for (const b of this.dom.toolButtons) b.setAttribute("aria-pressed", String(b.dataset.tool === t));
    this.dom.screen.dataset.tool = t;
    if (t === "fill" && this.painter.fillMode !== "pseudo") this.loadFeatures();  // both bound by features
    this.drawOverlay();
  }

  /** @param {number} cid */
  setClass(cid) {
    this.painter.classId = cid;
    try { localStorage.setItem(this.classKey, String(cid)); } catch { /* private mode: not kept */ }
    for (const b of this.dom.classButtons) b.setAttribute("aria-checked", String(Number(b.dataset.class) === cid));
    if (this.painter.tool === "eraser" || this.painter.tool === "picker") this.setTool("brush");
  }

  /** Show or hide one class on the label layer (painting it still works). @param {number} cid */
  toggleClass(cid) {
    const shown = this.overlays.toggleClass(cid);
    const eye = this.dom.eyeButtons.find((b) => Number(b.dataset.hideClass) === cid);
    if (eye) { eye.setAttribute("aria-pressed", String(!shown)); eye.textContent = shown ? "◉" : "○"; }
    this.scheduleMinimap();
  }

  /** @param {number} r brush radius (grid px), rounded to a half and kept in 0.5–64 */
  setSize(r) {
    this.painter.radius = Math.max(0.5, Math.min(64, Math.round(r * 2) / 2));
    this.dom.sizeInput.value = String(this.painter.radius);
    this.dom.sizeLabel.textContent = String(this.painter.radius);
    this.drawOverlay();
  }

  /** One step smaller or bigger: by 0.5 px up to 4, by 25 % above. @param {1|-1} dir */
  stepSize(dir) {
    const r = this.painter.radius;
    if (dir > 0) this.setSize(r >= 4 ? r * 1.25 : r + 0.5);
    else this.setSize(r > 4 ? r / 1.25 : r - 0.5);
  }

  /** The fill-mode select changed. */
  fillModeChanged() {
    this.painter.fillMode = /** @type {import('./tools.js').FillMode} */ (this.dom.fillSelect.value);
    if (this.painter.fillMode !== "pseudo") this.loadFeatures();
  }

  cycleFillMode() {
    const select = this.dom.fillSelect, modes = Object.keys(FILL_MODES);
    select.value = modes[(modes.indexOf(select.value) + 1) % modes.length];
    this.fillModeChanged();
    toast(`Fill: ${FILL_MODES[/** @type {import('./tools.js').FillMode} */ (select.value)]}`);
  }

  /** The base map's pixels bound the feature-aware fills. */
  async loadFeatures() {
    const name = this.dom.baseSelect.value;
    if (name) this.painter.features = await this.layers.basePixels(name);
  }

  /** @param {string} name */
  async setBase(name) {
    this.dom.baseSelect.value = name;
    try {
      this.baseLayer.canvas = await this.layers.base(name);
      this.minimap.sources = [this.baseLayer.canvas, this.overlays.canvas.labels];
      this.minimap.update();
      this.painter.features = null;
      if (this.painter.fillMode !== "pseudo") await this.loadFeatures();
      this.renderer.invalidate();
      this.renderer.request(this.vp);
    } catch (e) { toast(`Base map ${name}: ${errorText(e)}`, "error"); }
  }

  /** @param {number} step */
  cycleBase(step) {
    const names = this.layers.bases.map((b) => b.name);
    if (!names.length) return;
    const k = (names.indexOf(this.dom.baseSelect.value) + step + names.length) % names.length;
    this.setBase(names[k]);
  }

  /** @param {import('./overlays.js').OverlayId} oid */
  toggleOverlay(oid) {
    if (!this.overlays.toggle(oid)) toast(`No ${OVERLAYS.find((o) => o.id === oid)?.label.toLowerCase()} for this scan`);
  }

  /** The colour-blind checkbox changed: keep the choice, repaint the uncertainty maps. */
  colourblindChanged() {
    const on = this.dom.cbToggle.checked;
    localStorage.setItem(CB_KEY, on ? "1" : "0");
    this.overlays.repaintUncertainty(on);
    this.renderer.request(this.vp);
  }

  toggleColourblind() {
    this.dom.cbToggle.checked = !this.dom.cbToggle.checked;
    this.colourblindChanged();
  }

  // -- edits -------------------------------------------------------------------------------------

  /** The mask was edited by `ch`: repaint its rectangle, log effort, mark the session. @param {import('../labelbuffer.js').Change|null} ch */
  changed(ch, record = true) {
    if (!ch) return;
    this.overlays.repaintLabels(ch.rect);
    this.renderer.request(this.vp, ch.rect);
    if (record) {
      this.effort.record(ch.tool, ch.index.length);
      this.session.touch(ch);
    }
  }

  /** A whole edit is finished (stroke end, fill, undo…). */
  edited() {
    this.session.markEdited();
    this.presence.edited();  // the first edit after a pause tells the others at once
    this.dom.undoBtn.disabled = !this.history.undoStack.length;
    this.dom.redoBtn.disabled = !this.history.redoStack.length;
    this.scheduleMinimap();
  }

  /** Everything was replaced (merge, reload, restored draft, revert). */
  afterReplace() {
    this.history.clear();
    this.overlays.repaintLabels();
    if (!this.session.conflict) {
      this.dom.conflictPanel.hidden = true;
      this.overlays.hideDiff(false, false);
    }
    this.dom.undoBtn.disabled = this.dom.redoBtn.disabled = true;
    this.renderer.invalidate();
    this.renderer.request(this.vp);
    this.minimap.update();
  }

  undo() {
    const ch = this.history.undo();
    if (!ch) return;
    this.buffer.revert(ch);
    this.changed(ch, false);
    this.effort.touch();
    this.edited();
  }

  redo() {
    const ch = this.history.redo();
    if (!ch) return;
    this.buffer.replay(ch);
    this.changed(ch, false);
    this.effort.touch();
    this.edited();
  }

  acceptConfident() {
    const { painter, dom } = this;
    painter.threshold = Number(dom.thresholdInput.value);
    painter.onlyUnlabelled = dom.onlyUnlabelled.checked;
    const ch = painter.acceptConfident();
    if (!ch) { toast(this.layers.confidence ? "Nothing to accept at this threshold" : "No confidence map for this scan"); return; }
    this.history.add(ch);
    this.changed(ch);
    this.edited();
    toast(`Accepted the pseudo-label on ${ch.index.length.toLocaleString()} pixels`);
  }

  // -- drawing -----------------------------------------------------------------------------------

  drawOverlay() { this.canvas?.drawOverlay(); }

  scheduleMinimap() {
    clearTimeout(this._minimapTimer);
    this._minimapTimer = window.setTimeout(() => this.minimap.update(), 300);
  }

  /** @returns {import('../keys.js').Shortcut[]} */
  shortcuts() { return annotateShortcuts(this); }

  /** Keep a draft of unsaved work; stop the link, the canvas listeners, the timers, presence. */
  close() {
    this.link?.stop();
    this.canvas?.detach();
    this.session.close();
    this.presence.stop();
    clearTimeout(this._minimapTimer);
  }
}
