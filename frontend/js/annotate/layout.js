// @ts-check
/**
 * The annotate view's DOM: toolbar (tools, brush size, fill mode, undo / redo / save, presence,
 * the 3D viewer), the class palette with its show/hide eyes, the canvas stage and the side panels.
 * Elements only: the controller fills the panels and the view wires the events.
 */

import { h } from "../dom.js";
import { tip } from "../keys.js";
import { TOOLS, FILL_MODES } from "./tools.js";
import { scanInfo } from "./scaninfo.js";

/**
 * @typedef {Object} LayoutInput
 * @property {import('../api.js').Scan} scan
 * @property {number} projectId
 * @property {import('../api.js').ClassInfo[]} palette the paintable classes (void left out)
 * @property {import('./layers.js').BaseInfo[]} bases
 * @property {import('./tools.js').Painter} painter its settings are the controls' first values
 * @property {boolean} review opened from a review item (its panel is shown)
 * @property {boolean} cividis the colour-blind-safe uncertainty map is on
 * @property {HTMLElement} presence who else is here (toolbar)
 */

/** @typedef {ReturnType<typeof buildLayout>} AnnotateDom */

/** @param {LayoutInput} o */
export function buildLayout(o) {
  const { scan, painter } = o;
  const W = /** @type {number} */ (scan.width), H = /** @type {number} */ (scan.height);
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
    const b = h("button", { class: "tool", "data-tool": t.id, title: tip(t.label, t.keys), "aria-label": t.label });
    b.innerHTML = `<svg viewBox="0 0 16 16" width="18" height="18" aria-hidden="true"><path d="${t.icon}" fill="none" stroke="currentColor" stroke-width="1.4" stroke-linejoin="round" stroke-linecap="round"/></svg>`;
    return b;
  });
  const classButtons = o.palette.map((c, k) => h("button", { class: "class", "data-class": c.id, style: `--c:${c.color}`,
    title: tip(c.name, k < 9 ? [String(k + 1)] : []) }, h("i", {}), k < 9 ? h("kbd", {}, String(k + 1)) : null, c.name));
  const eyeButtons = o.palette.map((c) => h("button", { class: "eye", "data-hide-class": c.id, "aria-pressed": "false",
    title: `Show / hide ${c.name} on the canvas`, "aria-label": `Hide ${c.name}` }, "◉"));
  const undoBtn = h("button", { id: "undo", title: tip("Undo stroke", ["ctrl+z"]) }, "↶");
  const redoBtn = h("button", { id: "redo", title: tip("Redo stroke", ["ctrl+shift+z", "ctrl+y"]) }, "↷");
  const saveBtn = h("button", { id: "save", class: "primary", title: tip("Save a new version", ["ctrl+s"]) }, "Save");
  const viewer = h("a", { id: "open-3d", href: `${location.protocol}//${location.hostname}:8080/?scan=${scan.id}`, target: "_blank", rel: "noopener", title: "Open this scan in the 3D viewer" }, "3D viewer ↗");
  const baseSelect = h("select", { id: "base-layer", title: tip("Base map", ["n", "shift+n"]) },
    ...o.bases.map((b) => h("option", { value: b.name }, `${b.name} (${b.kind})`)));
  const cbToggle = h("input", { id: "colourblind", type: "checkbox", checked: o.cividis });
  const thresholdInput = h("input", { id: "accept-threshold", type: "range", min: 0, max: 1, step: 0.01, value: painter.threshold, title: "Confidence threshold" });
  const thresholdLabel = h("output", {}, painter.threshold.toFixed(2));
  const onlyUnlabelled = h("input", { id: "accept-only-unlabelled", type: "checkbox", checked: painter.onlyUnlabelled });
  const acceptBtn = h("button", { id: "accept-confident", title: tip("Accept the pseudo-label where confidence ≥ threshold", ["shift+a"]) }, "Accept where confidence ≥ t");
  const minimapCanvas = h("canvas", { id: "minimap", width: 280, height: Math.max(40, Math.round(280 * H / W)), title: "Minimap: click or drag to move the view" });
  const overlayList = h("ul", { class: "overlays" });
  const reviewBox = h("section", { class: "panel-box", hidden: !o.review });
  const guidelineBox = h("details", { class: "panel-box guideline" });
  const historyBox = h("details", { class: "panel-box" });

  const root = h("div", { class: "annotate" },
    h("div", { class: "toolbar", role: "toolbar", "aria-label": "Tools" },
      h("a", { href: `#/projects/${o.projectId}`, class: "back", title: "Back to the scans" }, "←"),
      h("strong", { class: "scan-name" }, scan.name),
      h("span", { class: "group" }, ...toolButtons),
      h("label", { class: "group" }, "Size ", sizeInput, sizeLabel),
      h("label", { class: "group" }, "Fill ", fillSelect),
      h("span", { class: "group" }, undoBtn, redoBtn, saveBtn, saveState),
      h("span", { class: "spacer" }), o.presence, viewer),
    h("div", { class: "palette", role: "radiogroup", "aria-label": "Classes" }, ...classButtons.flatMap((b, k) => [b, eyeButtons[k]])),
    h("div", { class: "workspace" }, stage,
      h("aside", { class: "side" },
        minimapCanvas, conflictPanel, draftPanel, reviewBox, guidelineBox, historyBox, scanInfo(scan),
        h("section", { class: "panel-box" }, h("h3", {}, "Under the cursor"), readout),
        h("section", { class: "panel-box" }, h("h3", {}, "Layers"),
          h("label", {}, "Base ", baseSelect),
          overlayList,
          h("label", { title: tip("Colour-blind-safe uncertainty map (cividis)", ["k"]) }, cbToggle, " colour-blind-safe uncertainty map ", h("kbd", {}, "K"))),
        h("section", { class: "panel-box" }, h("h3", {}, "Accept pseudo-label"),
          h("label", {}, "t ", thresholdInput, thresholdLabel),
          h("label", {}, onlyUnlabelled, " only unlabelled pixels"), acceptBtn))));

  return {
    root, screen, overlay, stage, saveState, readout, conflictPanel, draftPanel, sizeInput, sizeLabel, fillSelect,
    toolButtons, classButtons, eyeButtons, undoBtn, redoBtn, saveBtn, viewer, baseSelect, cbToggle, thresholdInput,
    thresholdLabel, onlyUnlabelled, acceptBtn, minimapCanvas, overlayList, reviewBox, guidelineBox, historyBox,
  };
}
