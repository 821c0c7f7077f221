// @ts-check
/**
 * The annotate view of one scan: base map + overlays on a wrap-around canvas, painting tools,
 * undo/redo per stroke, save with the version it was based on (conflicts merged, never lost),
 * a local draft, the hover readout, the minimap, and the review item that opened it.
 */

import * as api from "../api.js";
import { h, toast, errorText } from "../dom.js";
import { History } from "../history.js";
import { LabelBuffer, UNLABELLED } from "../labelbuffer.js";
import { Renderer, makeCanvas, packPalette, paintIds } from "../renderer.js";
import { Viewport } from "../viewport.js";
import { colormapLut, paintScalar, robustMax } from "../colormap.js";
import { DIFF_PALETTE } from "../merge.js";
import { setViewShortcuts, tip } from "../keys.js";
import { ScanLayers } from "../annotate/layers.js";
import { Painter, TOOLS, FILL_MODES } from "../annotate/tools.js";
import { LabelSession } from "../annotate/session.js";
import { Effort } from "../annotate/effort.js";
import { Minimap } from "../annotate/minimap.js";
import { showConflict, offerDraft } from "../annotate/panels.js";
import { attachCanvas } from "../annotate/canvas.js";
import { mountGuideline } from "../annotate/guideline.js";
import { linkViewer } from "../annotate/link.js";
import { scanInfo } from "../annotate/scaninfo.js";
import { mountHistory } from "../annotate/history.js";
import { startPresence } from "../annotate/presence.js";
import { classVisibility, hatch } from "../annotate/classview.js";

/** @typedef {"pseudo"|"mi"|"entropy"|"labels"|"error"|"diff"} OverlayId */
/** @type {Array<{id: OverlayId, label: string, key: string, opacity: number, visible: boolean, live?: boolean}>} */
const OVERLAYS = [
  { id: "pseudo", label: "Pseudo-label", key: "q", opacity: 0.35, visible: true },
  { id: "labels", label: "Current labels", key: "w", opacity: 0.6, visible: true, live: true },
  { id: "mi", label: "Uncertainty: mutual information", key: "m", opacity: 0.75, visible: false },
  { id: "entropy", label: "Uncertainty: total (entropy)", key: "t", opacity: 0.75, visible: false },
  { id: "error", label: "Error against ground truth", key: "x", opacity: 0.85, visible: false, live: true },
  { id: "diff", label: "Conflict diff", key: "d", opacity: 0.9, visible: false, live: true },
];
const ERROR_PALETTE = (() => { const p = new Uint32Array(256); p[1] = 0xff2020ff; return p; })();
const CB_KEY = "spherelabel.colourblind";

/** @param {HTMLElement} root @param {{id: number|null, query: URLSearchParams}} params */
export async function mount(root, { id, query }) {
  const t0 = /** @type {any} */ (window).__routeStart ?? performance.now();
  if (!id) throw new Error("no scan id in the address");
  const scan = await api.scan(id);
  if (scan.status !== "ready" || !scan.height || !scan.width) throw new Error(`scan ${scan.name} is ${scan.status}: wait for its ingest`);
  const H = scan.height, W = scan.width;
  const [project, layers, user, members] = await Promise.all([api.project(scan.project_id), ScanLayers.open(id, H, W), api.me(), api.members(scan.project_id)]);
  const classes = project.classes;
  const palette = classes.filter((c) => c.id !== project.void);
  const className = (/** @type {number} */ v) => v === UNLABELLED ? "unlabelled" : (classes.find((c) => c.id === v)?.name ?? `class ${v}`);

  const buffer = new LabelBuffer(H, W);
  const history = new History();
  const effort = new Effort();
  const painter = new Painter(buffer, layers);
  const classKey = `spherelabel.class.${project.id}`;  // the chosen class survives a reload
  const kept = localStorage.getItem(classKey);
  painter.classId = palette.find((c) => kept !== null && c.id === Number(kept))?.id ?? (palette[0] ? palette[0].id : 0);
  const vp = new Viewport(H, W);

  // -- DOM ----------------------------------------------------------------------------------
  const screen = h("canvas", { id: "screen", "aria-label": `Label canvas of ${scan.name}`, tabindex: 0 });
  const overlay = h("canvas", { id: "overlay", "aria-hidden": "true" });
  const stage = h("div", { class: "stage" }, screen, overlay);
  const saveState = h("span", { id: "save-state", "data-state": "clean", role: "status" }, "loading…");
  const readout = h("dl", { id: "readout", class: "readout" });
  const conflictPanel = h("section", { id: "conflict-panel", class: "panel-box conflict", hidden: true });
  const draftPanel = h("section", { id: "draft-panel", class: "panel-box", hidden: true });
  const sizeInput = h("input", { id: "brush-size", type: "range", min: 0.5, max: 64, step: 0.5, value: painter.radius, title: tip("Brush size", ["[", "]"]) });
  const sizeLabel = h("output", { for: "brush-size" }, String(painter.radius));
  const fillSelect = h("select", { id: "fill-mode", title: tip("Flood fill mode", ["shift+f"]) },
    ...Object.entries(FILL_MODES).map(([k, v]) => h("option", { value: k, selected: k === painter.fillMode }, v)));
  const toolButtons = TOOLS.map((t) => {
    const b = h("button", { class: "tool", "data-tool": t.id, title: tip(t.label, t.keys), "aria-label": t.label, onclick: () => setTool(t.id) });
    b.innerHTML = `<svg viewBox="0 0 16 16" width="18" height="18" aria-hidden="true"><path d="${t.icon}" fill="none" stroke="currentColor" stroke-width="1.4" stroke-linejoin="round" stroke-linecap="round"/></svg>`;
    return b;
  });
  const classButtons = palette.map((c, k) => h("button", { class: "class", "data-class": c.id, style: `--c:${c.color}`,
    title: tip(c.name, k < 9 ? [String(k + 1)] : []), onclick: () => setClass(c.id) }, h("i", {}), k < 9 ? h("kbd", {}, String(k + 1)) : null, c.name));
  const eyeButtons = palette.map((c) => h("button", { class: "eye", "data-hide-class": c.id, "aria-pressed": "false",
    title: `Show / hide ${c.name} on the canvas`, "aria-label": `Hide ${c.name}`, onclick: () => toggleClass(c.id) }, "◉"));
  const undoBtn = h("button", { id: "undo", title: tip("Undo stroke", ["ctrl+z"]), onclick: () => undo() }, "↶");
  const redoBtn = h("button", { id: "redo", title: tip("Redo stroke", ["ctrl+shift+z", "ctrl+y"]), onclick: () => redo() }, "↷");
  const saveBtn = h("button", { id: "save", class: "primary", title: tip("Save a new version", ["ctrl+s"]), onclick: () => session.save() }, "Save");
  const viewer = h("a", { id: "open-3d", href: `${location.protocol}//${location.hostname}:8080/?scan=${id}`, target: "_blank", rel: "noopener", title: "Open this scan in the 3D viewer" }, "3D viewer ↗");
  const baseSelect = h("select", { id: "base-layer", title: tip("Base map", ["n", "shift+n"]) },
    ...layers.bases.map((b) => h("option", { value: b.name }, `${b.name} (${b.kind})`)));
  const cbToggle = h("input", { id: "colourblind", type: "checkbox", checked: localStorage.getItem(CB_KEY) === "1" });
  const thresholdInput = h("input", { id: "accept-threshold", type: "range", min: 0, max: 1, step: 0.01, value: painter.threshold, title: "Confidence threshold" });
  const thresholdLabel = h("output", {}, painter.threshold.toFixed(2));
  const onlyUnlabelled = h("input", { id: "accept-only-unlabelled", type: "checkbox", checked: painter.onlyUnlabelled });
  const acceptBtn = h("button", { id: "accept-confident", title: tip("Accept the pseudo-label where confidence ≥ threshold", ["shift+a"]), onclick: () => acceptConfident() }, "Accept where confidence ≥ t");
  const minimapCanvas = h("canvas", { id: "minimap", width: 280, height: Math.max(40, Math.round(280 * H / W)), title: "Minimap: click or drag to move the view" });

  /** @type {Record<string, {input: HTMLInputElement, slider: HTMLInputElement}>} */
  const overlayControls = {};
  const overlayRows = OVERLAYS.map((o) => {
    const input = h("input", { type: "checkbox", id: `layer-${o.id}`, checked: o.visible, onchange: () => applyOverlay(o.id) });
    const slider = h("input", { type: "range", min: 0, max: 1, step: 0.05, value: o.opacity, id: `opacity-${o.id}`, "aria-label": `${o.label} opacity`, oninput: () => applyOverlay(o.id) });
    overlayControls[o.id] = { input, slider };
    return h("li", { "data-overlay": o.id }, h("label", { title: tip(`Show / hide: ${o.label}`, [o.key]) }, input, ` ${o.label} `, h("kbd", {}, o.key.toUpperCase())), slider);
  });
  const reviewId = query.get("review");
  const reviewBox = h("section", { class: "panel-box", hidden: !reviewId });
  const guidelineBox = h("details", { class: "panel-box guideline" });
  const historyBox = /** @type {HTMLDetailsElement} */ (h("details", { class: "panel-box" }));
  // a heartbeat: who else has this scan open, and is painting (the session knows my last edit)
  const presence = startPresence(id, () => session.lastEdit,
    Number(query.get("presence") || localStorage.getItem("spherelabel.presenceMs") || 5000));
  mountGuideline(guidelineBox, project.id, { role: api.projectRole(user, members) || "" })  // the role in this project.catch((e) => toast(`Guideline: ${errorText(e)}`, "error"));

  root.append(h("div", { class: "annotate" },
    h("div", { class: "toolbar", role: "toolbar", "aria-label": "Tools" },
      h("a", { href: `#/projects/${project.id}`, class: "back", title: "Back to the scans" }, "←"),
      h("strong", { class: "scan-name" }, scan.name),
      h("span", { class: "group" }, ...toolButtons),
      h("label", { class: "group" }, "Size ", sizeInput, sizeLabel),
      h("label", { class: "group" }, "Fill ", fillSelect),
      h("span", { class: "group" }, undoBtn, redoBtn, saveBtn, saveState),
      h("span", { class: "spacer" }), presence.el, viewer),
    h("div", { class: "palette", role: "radiogroup", "aria-label": "Classes" }, ...classButtons.flatMap((b, k) => [b, eyeButtons[k]])),
    h("div", { class: "workspace" }, stage,
      h("aside", { class: "side" },
        minimapCanvas, conflictPanel, draftPanel, reviewBox, guidelineBox, historyBox, scanInfo(scan),
        h("section", { class: "panel-box" }, h("h3", {}, "Under the cursor"), readout),
        h("section", { class: "panel-box" }, h("h3", {}, "Layers"),
          h("label", {}, "Base ", baseSelect),
          h("ul", { class: "overlays" }, ...overlayRows),
          h("label", { title: tip("Colour-blind-safe uncertainty map (cividis)", ["k"]) }, cbToggle, " colour-blind-safe uncertainty map ", h("kbd", {}, "K"))),
        h("section", { class: "panel-box" }, h("h3", {}, "Accept pseudo-label"),
          h("label", {}, "t ", thresholdInput, thresholdLabel),
          h("label", {}, onlyUnlabelled, " only unlabelled pixels"), acceptBtn)))));

  // -- layers and rendering --------------------------------------------------------------------
  const renderer = new Renderer(screen, H, W);
  const labelCanvas = makeCanvas(W, H), pseudoCanvas = makeCanvas(W, H), miCanvas = makeCanvas(W, H);
  const entropyCanvas = makeCanvas(W, H), errorCanvas = makeCanvas(W, H), diffCanvas = makeCanvas(W, H);
  const errorIds = new Uint8Array(H * W);
  const labelPalette = packPalette(classes);  // a hidden class is transparent in it (classview)
  const shownClasses = classVisibility(labelPalette);
  /** @type {Record<OverlayId, HTMLCanvasElement>} */
  const overlayCanvas = { pseudo: pseudoCanvas, mi: miCanvas, entropy: entropyCanvas, labels: labelCanvas, error: errorCanvas, diff: diffCanvas };
  /** @type {Record<OverlayId, boolean>} */
  const available = { pseudo: false, mi: false, entropy: false, labels: true, error: false, diff: false };
  const baseLayer = { canvas: /** @type {ImageBitmap|HTMLCanvasElement} */ (makeCanvas(1, 1)), opacity: 1, visible: true };
  renderer.setLayer("base", baseLayer);
  for (const o of OVERLAYS) renderer.setLayer(o.id, { canvas: overlayCanvas[o.id], opacity: o.opacity, visible: false, live: o.live });

  const session = new LabelSession({
    scanId: id, user: user.name, buffer, effort,
    autosaveMs: Number(query.get("autosave") || localStorage.getItem("spherelabel.autosaveMs") || 30000),
    onState: (state, text) => {
      saveState.dataset.state = state;
      saveState.textContent = text;
      saveBtn.disabled = state === "saving";
    },
    onConflict: (c) => {
      paintIds(diffCanvas, c.summary.diff, DIFF_PALETTE);
      available.diff = true;
      overlayControls.diff.input.checked = true;
      applyOverlay("diff");
      showConflict(conflictPanel, c, session.baseVersion, {
        merge: async () => { await session.mergeConflict(); afterReplace(); },
        reload: async () => { await session.reloadTheirs(); afterReplace(); },
        toggleDiff: () => toggleOverlay("diff"),
      });
    },
    onSaved: (row) => { if (reviewId) reviewBox.dataset.version = String(row.version); historyPanel.refresh(); },
    onMerged: (row) => {
      paintIds(labelCanvas, buffer.data, labelPalette);
      repaintError();
      renderer.invalidate();
      renderer.request(vp);
      scheduleMinimap();
      toast(`Saved as v${row.version}, merged with the work saved since`);
    },
  });

  const historyPanel = mountHistory(historyBox, id, {
    version: () => session.baseVersion,
    dirty: () => session.dirty,
    show: (mask) => {  // that version's classes where it differs from the canvas
      const ids = new Uint8Array(mask.length).fill(UNLABELLED);
      for (let i = 0; i < mask.length; i++) if (mask[i] !== buffer.data[i]) ids[i] = mask[i];
      paintIds(diffCanvas, ids, labelPalette);
      available.diff = true;
      overlayControls.diff.input.checked = true;
      applyOverlay("diff");
    },
    hide: () => {
      available.diff = session.conflict !== null;
      overlayControls.diff.input.checked = false;
      applyOverlay("diff");
    },
    reverted: async () => { await session.load(); afterReplace(); },
  });

  const [bitmap, draft, problems] = await Promise.all([
    layers.bases.length ? layers.base(layers.bases[0].name) : Promise.resolve(null),
    session.load(),
    layers.loadArrays(),
  ]);
  if (bitmap) baseLayer.canvas = bitmap;
  paintIds(labelCanvas, buffer.data, labelPalette);
  if (layers.pseudo) {  // hatched, so it never passes for the labels under it
    paintIds(pseudoCanvas, layers.pseudo, shownClasses.full);
    hatch(pseudoCanvas);
    available.pseudo = true;
  }
  if (layers.gt) { available.error = true; }
  repaintUncertainty();
  for (const o of OVERLAYS) applyOverlay(o.id, false);
  if (problems.length) toast(`Some layers did not load: ${problems.join("; ")}`, "error");

  const minimap = new Minimap(minimapCanvas, vp, () => ({ width: screen.width, height: screen.height }), () => { renderer.request(vp); drawOverlay(); });
  minimap.sources = [baseLayer.canvas, labelCanvas];
  renderer.afterDraw = () => minimap.draw();

  // -- state changes ----------------------------------------------------------------------------
  function repaintUncertainty() {
    const lut = colormapLut(cbToggle.checked ? "cividis" : "inferno");
    if (layers.mi) { paintScalar(miCanvas, layers.mi, lut, robustMax(layers.mi)); available.mi = true; }
    if (layers.entropy) { paintScalar(entropyCanvas, layers.entropy, lut, robustMax(layers.entropy)); available.entropy = true; }
    renderer.invalidate();
  }

  /** @param {import('../renderer.js').Rect} [rect] */
  function repaintError(rect) {
    const gt = layers.gt;
    if (!gt || !overlayControls.error.input.checked) return;
    const { r0, r1, c0, c1 } = rect || { r0: 0, r1: H - 1, c0: 0, c1: W - 1 };
    const d = buffer.data;
    for (let r = r0; r <= r1; r++) {
      for (let c = c0; c <= c1; c++) {
        const i = r * W + c;
        errorIds[i] = gt[i] !== UNLABELLED && d[i] !== UNLABELLED && gt[i] !== d[i] ? 1 : 0;
      }
    }
    paintIds(errorCanvas, errorIds, ERROR_PALETTE, rect);
  }

  /** @param {OverlayId} oid @param {boolean} [draw] */
  function applyOverlay(oid, draw = true) {
    const layer = renderer.layers.get(oid);
    if (!layer) return;
    const ctl = overlayControls[oid];
    ctl.input.disabled = !available[oid];
    ctl.slider.disabled = !available[oid];
    layer.visible = available[oid] && ctl.input.checked;
    layer.opacity = Number(ctl.slider.value);
    if (oid === "error" && layer.visible) repaintError();
    renderer.invalidate();
    if (draw) renderer.request(vp);
  }

  /** @param {OverlayId} oid */
  function toggleOverlay(oid) {
    if (!available[oid]) { toast(`No ${OVERLAYS.find((o) => o.id === oid)?.label.toLowerCase()} for this scan`); return; }
    overlayControls[oid].input.checked = !overlayControls[oid].input.checked;
    applyOverlay(oid);
  }

  /** @param {import('../annotate/tools.js').ToolId} t */
  function setTool(t) {
    painter.tool = t;
    cancelShape();
    for (const b of toolButtons) b.setAttribute("aria-pressed", String(b.dataset.tool === t));
    screen.dataset.tool = t;
    if (t === "fill" && painter.fillMode !== "pseudo") loadFeatures();  // both bound by features
    drawOverlay();
  }

  /** Show or hide one class on the label layer (painting it still works). @param {number} cid */
  function toggleClass(cid) {
    const shown = shownClasses.toggle(cid);
    const eye = eyeButtons.find((b) => Number(b.dataset.hideClass) === cid);
    if (eye) { eye.setAttribute("aria-pressed", String(!shown)); eye.textContent = shown ? "◉" : "○"; }
    paintIds(labelCanvas, buffer.data, labelPalette);
    renderer.invalidate();
    renderer.request(vp);
    scheduleMinimap();
  }

  /** @param {number} cid */
  function setClass(cid) {
    painter.classId = cid;
    try { localStorage.setItem(classKey, String(cid)); } catch { /* private mode: not kept */ }
    for (const b of classButtons) b.setAttribute("aria-checked", String(Number(b.dataset.class) === cid));
    if (painter.tool === "eraser" || painter.tool === "picker") setTool("brush");
  }

  /** @param {number} r */
  function setSize(r) {
    painter.radius = Math.max(0.5, Math.min(64, Math.round(r * 2) / 2));
    sizeInput.value = String(painter.radius);
    sizeLabel.textContent = String(painter.radius);
    drawOverlay();
  }

  async function loadFeatures() {
    const name = baseSelect.value;
    if (name) painter.features = await layers.basePixels(name);
  }

  async function setBase(/** @type {string} */ name) {
    baseSelect.value = name;
    try {
      baseLayer.canvas = await layers.base(name);
      minimap.sources = [baseLayer.canvas, labelCanvas];
      minimap.update();
      painter.features = null;
      if (painter.fillMode !== "pseudo") await loadFeatures();
      renderer.invalidate();
      renderer.request(vp);
    } catch (e) { toast(`Base map ${name}: ${errorText(e)}`, "error"); }
  }

  /** @param {number} step */
  function cycleBase(step) {
    const names = layers.bases.map((b) => b.name);
    if (!names.length) return;
    const k = (names.indexOf(baseSelect.value) + step + names.length) % names.length;
    setBase(names[k]);
  }

  /** The mask was edited by `ch`: repaint its rectangle, log effort, mark the session. @param {import('../labelbuffer.js').Change|null} ch */
  function changed(ch, record = true) {
    if (!ch) return;
    paintIds(labelCanvas, buffer.data, labelPalette, ch.rect);
    repaintError(ch.rect);
    renderer.request(vp, ch.rect);
    if (record) {
      effort.record(ch.tool, ch.index.length);
      session.touch(ch);
    }
  }

  /** A whole edit is finished (stroke end, fill, undo…). */
  function edited() {
    session.markEdited();
    undoBtn.disabled = !history.undoStack.length;
    redoBtn.disabled = !history.redoStack.length;
    scheduleMinimap();
  }

  /** @type {number|undefined} */
  let minimapTimer;
  function scheduleMinimap() {
    clearTimeout(minimapTimer);
    minimapTimer = window.setTimeout(() => minimap.update(), 300);
  }

  /** Everything was replaced (merge, reload, restored draft). */
  function afterReplace() {
    history.clear();
    paintIds(labelCanvas, buffer.data, labelPalette);
    repaintError();
    if (!session.conflict) {
      conflictPanel.hidden = true;
      available.diff = false;
      overlayControls.diff.input.checked = false;
      applyOverlay("diff", false);
    }
    undoBtn.disabled = redoBtn.disabled = true;
    renderer.invalidate();
    renderer.request(vp);
    minimap.update();
  }

  function undo() {
    const ch = history.undo();
    if (!ch) return;
    buffer.revert(ch);
    changed(ch, false);
    effort.touch();
    edited();
  }

  function redo() {
    const ch = history.redo();
    if (!ch) return;
    buffer.replay(ch);
    changed(ch, false);
    effort.touch();
    edited();
  }

  function acceptConfident() {
    painter.threshold = Number(thresholdInput.value);
    painter.onlyUnlabelled = onlyUnlabelled.checked;
    const ch = painter.acceptConfident();
    if (!ch) { toast(layers.confidence ? "Nothing to accept at this threshold" : "No confidence map for this scan"); return; }
    history.add(ch);
    changed(ch);
    edited();
    toast(`Accepted the pseudo-label on ${ch.index.length.toLocaleString()} pixels`);
  }

  // -- canvas interaction -------------------------------------------------------------------------
  const canvasCtl = attachCanvas({
    screen, overlay, stage, vp, renderer, painter, history, effort, layers, classes: className,
    readout, onChange: changed, onEdited: edited, onPick: (v) => setClass(v),
  });
  const { drawOverlay, cancelShape, closeShape, fit } = canvasCtl;

  // -- controls ---------------------------------------------------------------------------------
  sizeInput.addEventListener("input", () => setSize(Number(sizeInput.value)));
  fillSelect.addEventListener("change", () => {
    painter.fillMode = /** @type {import('../annotate/tools.js').FillMode} */ (fillSelect.value);
    if (painter.fillMode !== "pseudo") loadFeatures();
  });
  baseSelect.addEventListener("change", () => setBase(baseSelect.value));
  cbToggle.addEventListener("change", () => {
    localStorage.setItem(CB_KEY, cbToggle.checked ? "1" : "0");
    repaintUncertainty();
    renderer.request(vp);
  });
  thresholdInput.addEventListener("input", () => { thresholdLabel.textContent = Number(thresholdInput.value).toFixed(2); });

  const shortcuts = [
    ...TOOLS.map((t) => ({ keys: t.keys, label: t.label, group: "Tools", run: () => setTool(t.id) })),
    { keys: ["shift+f"], label: "Cycle the flood-fill mode", group: "Tools", run: () => {
      const modes = Object.keys(FILL_MODES);
      fillSelect.value = modes[(modes.indexOf(fillSelect.value) + 1) % modes.length];
      fillSelect.dispatchEvent(new Event("change"));
      toast(`Fill: ${FILL_MODES[/** @type {import('../annotate/tools.js').FillMode} */ (fillSelect.value)]}`);
    } },
    { keys: ["["], label: "Smaller brush", group: "Tools", run: () => setSize(painter.radius > 4 ? painter.radius / 1.25 : painter.radius - 0.5) },
    { keys: ["]"], label: "Bigger brush", group: "Tools", run: () => setSize(painter.radius >= 4 ? painter.radius * 1.25 : painter.radius + 0.5) },
    { keys: ["shift+a"], label: "Accept the pseudo-label where confidence ≥ threshold", group: "Tools", run: acceptConfident },
    { keys: ["enter"], label: "Close the polygon", group: "Tools", run: () => closeShape() },
    { keys: ["escape"], label: "Cancel the polygon / lasso", group: "Tools", run: () => cancelShape() },
    ...palette.slice(0, 9).map((c, k) => ({ keys: [String(k + 1)], label: `Class: ${c.name}`, group: "Classes", run: () => setClass(c.id) })),
    ...OVERLAYS.map((o) => ({ keys: [o.key], label: `Show / hide: ${o.label}`, group: "Layers", run: () => toggleOverlay(o.id) })),
    { keys: ["n"], label: "Next base map", group: "Layers", run: () => cycleBase(1) },
    { keys: ["shift+n"], label: "Previous base map", group: "Layers", run: () => cycleBase(-1) },
    { keys: ["k"], label: "Colour-blind-safe uncertainty map", group: "Layers", run: () => { cbToggle.checked = !cbToggle.checked; cbToggle.dispatchEvent(new Event("change")); } },
    { keys: ["0", "home"], label: "Fit the whole scan", group: "View", run: () => fit() },
    { keys: ["=", "+"], label: "Zoom in", group: "View", run: () => canvasCtl.zoom(1.25) },
    { keys: ["-"], label: "Zoom out", group: "View", run: () => canvasCtl.zoom(0.8) },
    { keys: ["arrowleft"], label: "Pan left (wraps around)", group: "View", run: () => canvasCtl.pan(80, 0) },
    { keys: ["arrowright"], label: "Pan right (wraps around)", group: "View", run: () => canvasCtl.pan(-80, 0) },
    { keys: ["arrowup"], label: "Pan up", group: "View", run: () => canvasCtl.pan(0, 80) },
    { keys: ["arrowdown"], label: "Pan down", group: "View", run: () => canvasCtl.pan(0, -80) },
    { keys: ["space"], label: "Hold and drag to pan (or drag with the middle button)", group: "View", run: () => canvasCtl.holdPan(true) },
    { keys: ["ctrl+z"], label: "Undo the last stroke", group: "Edit", run: () => undo() },
    { keys: ["ctrl+shift+z", "ctrl+y"], label: "Redo", group: "Edit", run: () => redo() },
    { keys: ["ctrl+s"], label: "Save now (autosave runs too)", group: "Edit", run: () => session.save() },
  ];
  setViewShortcuts(shortcuts);

  // -- first render -------------------------------------------------------------------------------
  setTool("brush");
  setClass(painter.classId);
  undoBtn.disabled = redoBtn.disabled = true;
  const region = regionFromQuery(query);
  fit(region);
  renderer.draw(vp);
  minimap.update();
  /** @type {any} */ (window).__firstRenderMs = performance.now() - t0;
  // automation hook (browser tests, benchmarks): read the mask, find a pixel on screen
  /** @type {any} */ (window).__annotate = {
    labelAt: (/** @type {number} */ r, /** @type {number} */ c) => buffer.data[r * W + c],
    /** alpha (0–255) of an overlay's own pixel: what the canvas draws there, before blending */
    overlayAlpha: (/** @type {OverlayId} */ oid, /** @type {number} */ r, /** @type {number} */ c) =>
      /** @type {CanvasRenderingContext2D} */ (overlayCanvas[oid].getContext("2d")).getImageData(c, r, 1, 1).data[3],
    toClient: (/** @type {number} */ r, /** @type {number} */ c) => {
      const b = screen.getBoundingClientRect(), period = W * vp.scale;
      let [x, y] = vp.toScreen(r + 0.5, c + 0.5);
      while (x < 0) x += period;
      while (x >= screen.width && x - period >= 0) x -= period;
      return [b.left + x, b.top + y];
    },
    version: () => session.baseVersion,
    dirty: () => session.dirty,
  };
  screen.focus();

  if (draft) {
    offerDraft(draftPanel, draft, session.baseVersion, {
      restore: () => { session.restore(draft); draftPanel.hidden = true; afterReplace(); },
      discard: async () => { await session.discardDraft(); draftPanel.hidden = true; },
    });
  }
  if (reviewId && region) {
    canvasCtl.setRegion(region);
    reviewBox.append(h("h3", {}, `Review item #${reviewId}`),
      h("p", { class: "muted" }, "Correct the region, then mark it done (saves first)."),
      h("button", { id: "review-done", class: "primary", onclick: async () => {
        if (!(await session.save()) && session.dirty) { toast("Save did not go through: the item stays open", "error"); return; }
        try {
          await api.resolveReview(Number(reviewId), { resolution: "corrected", label_version: session.baseVersion || null });
          toast("Review item marked corrected");
          location.hash = `#/review/${project.id}`;
        } catch (e) { toast(errorText(e), "error"); }
      } }, "Mark corrected"));
  }

  // 2D <-> 3D: regions to the viewer, pixels picked in the viewer centre the canvas
  const link = linkViewer({ scanId: id, H, W,
    visible: () => { const [r0, c0] = vp.toGrid(0, 0), [r1, c1] = vp.toGrid(screen.width, screen.height); return { row0: r0, col0: c0, row1: r1, col1: c1 }; },
    centre: (r, c) => { vp.centreOn(r, c, screen.width, screen.height); renderer.request(vp); drawOverlay(); scheduleMinimap(); } });
  viewer.after(link.button);
  if (reviewId && region) link.sendRegion(region, "review");

  const onLeave = () => session.close();
  window.addEventListener("pagehide", onLeave);
  return {
    unmount: () => {
      window.removeEventListener("pagehide", onLeave);
      link.stop();
      canvasCtl.detach();
      session.close();
      presence.stop();
      clearTimeout(minimapTimer);
    },
  };
}

/** @param {URLSearchParams} q @returns {api.Region|null} */
function regionFromQuery(q) {
  const v = ["r0", "c0", "r1", "c1"].map((k) => Number(q.get(k)));
  if (v.some((x) => !Number.isFinite(x)) || !q.has("r0")) return null;
  return { row0: v[0], col0: v[1], row1: v[2], col1: v[3] };
}
