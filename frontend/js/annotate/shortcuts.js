// @ts-check
/**
 * The annotate view's keyboard shortcuts, grouped as the help overlay (`?`) lists them; each runs
 * a method of the controller. The tooltips of the controls name the same keys.
 */

import { TOOLS } from "./tools.js";
import { OVERLAYS } from "./overlays.js";

/**
 * @param {import('./controller.js').AnnotateController} ctl
 * @returns {import('../keys.js').Shortcut[]}
 */
export function annotateShortcuts(ctl) {
  const view = () => ctl.canvas;  // attached once the scan has loaded
  return [
    ...TOOLS.map((t) => ({ keys: t.keys, label: t.label, group: "Tools", run: () => ctl.setTool(t.id) })),
    { keys: ["shift+f"], label: "Cycle the flood-fill mode", group: "Tools", run: () => ctl.cycleFillMode() },
    { keys: ["["], label: "Smaller brush", group: "Tools", run: () => ctl.stepSize(-1) },
    { keys: ["]"], label: "Bigger brush", group: "Tools", run: () => ctl.stepSize(1) },
    { keys: ["shift+a"], label: "Accept the pseudo-label where confidence ≥ threshold", group: "Tools", run: () => ctl.acceptConfident() },
    { keys: ["enter"], label: "Close the polygon", group: "Tools", run: () => view()?.closeShape() },
    { keys: ["escape"], label: "Cancel the polygon / lasso", group: "Tools", run: () => view()?.cancelShape() },
    ...ctl.palette.slice(0, 9).map((c, k) => ({ keys: [String(k + 1)], label: `Class: ${c.name}`, group: "Classes", run: () => ctl.setClass(c.id) })),
    ...OVERLAYS.map((o) => ({ keys: [o.key], label: `Show / hide: ${o.label}`, group: "Layers", run: () => ctl.toggleOverlay(o.id) })),
    { keys: ["n"], label: "Next base map", group: "Layers", run: () => ctl.cycleBase(1) },
    { keys: ["shift+n"], label: "Previous base map", group: "Layers", run: () => ctl.cycleBase(-1) },
    { keys: ["k"], label: "Colour-blind-safe uncertainty map", group: "Layers", run: () => ctl.toggleColourblind() },
    { keys: ["0", "home"], label: "Fit the whole scan", group: "View", run: () => view()?.fit() },
    { keys: ["=", "+"], label: "Zoom in", group: "View", run: () => view()?.zoom(1.25) },
    { keys: ["-"], label: "Zoom out", group: "View", run: () => view()?.zoom(0.8) },
    { keys: ["arrowleft"], label: "Pan left (wraps around)", group: "View", run: () => view()?.pan(80, 0) },
    { keys: ["arrowright"], label: "Pan right (wraps around)", group: "View", run: () => view()?.pan(-80, 0) },
    { keys: ["arrowup"], label: "Pan up", group: "View", run: () => view()?.pan(0, 80) },
    { keys: ["arrowdown"], label: "Pan down", group: "View", run: () => view()?.pan(0, -80) },
    { keys: ["space"], label: "Hold and drag to pan (or drag with the middle button)", group: "View", run: () => view()?.holdPan(true) },
    { keys: ["ctrl+z"], label: "Undo the last stroke", group: "Edit", run: () => ctl.undo() },
    { keys: ["ctrl+shift+z", "ctrl+y"], label: "Redo", group: "Edit", run: () => ctl.redo() },
    { keys: ["ctrl+s"], label: "Save now (autosave runs too)", group: "Edit", run: () => ctl.save() },
  ];
}
