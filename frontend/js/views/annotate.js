// @ts-check
/**
 * The annotate view of one scan: base map + overlays on a wrap-around canvas, painting tools,
 * undo/redo per stroke, save with the version it was based on (conflicts merged, never lost),
 * a local draft, the hover readout, the minimap, and the review item that opened it. The state
 * and what the controls do live in `AnnotateController`; this module fetches the scan, builds
 * the controller and wires the controls' events and the keys to it.
 */

import * as api from "../api.js";
import { setViewShortcuts } from "../keys.js";
import { ScanLayers } from "../annotate/layers.js";
import { AnnotateController } from "../annotate/controller.js";

/** @param {HTMLElement} root @param {{id: number|null, query: URLSearchParams}} params */
export async function mount(root, { id, query }) {
  const t0 = /** @type {any} */ (window).__routeStart ?? performance.now();
  if (!id) throw new Error("no scan id in the address");
  const scan = await api.scan(id);
  if (scan.status !== "ready" || !scan.height || !scan.width) throw new Error(`scan ${scan.name} is ${scan.status}: wait for its ingest`);
  const [project, layers, user, members] = await Promise.all([
    api.project(scan.project_id), ScanLayers.open(id, scan.height, scan.width), api.me(), api.members(scan.project_id)]);

  const ctl = new AnnotateController({ scan, project, layers, user, members, query });
  root.append(ctl.dom.root);
  const draft = await ctl.load();
  wire(ctl);
  ctl.start(t0, draft);

  const onLeave = () => { ctl.session.close(); ctl.presence.stop(); };  // a closed tab has left
  window.addEventListener("pagehide", onLeave);
  return {
    unmount: () => {
      window.removeEventListener("pagehide", onLeave);
      ctl.close();
    },
  };
}

/** The controls' events and the view's keys, each to a controller method. @param {AnnotateController} ctl */
function wire(ctl) {
  const d = ctl.dom;
  for (const b of d.toolButtons) {
    b.addEventListener("click", () => ctl.setTool(/** @type {import('../annotate/tools.js').ToolId} */ (b.dataset.tool)));
  }
  for (const b of d.classButtons) b.addEventListener("click", () => ctl.setClass(Number(b.dataset.class)));
  for (const b of d.eyeButtons) b.addEventListener("click", () => ctl.toggleClass(Number(b.dataset.hideClass)));
  d.undoBtn.addEventListener("click", () => ctl.undo());
  d.redoBtn.addEventListener("click", () => ctl.redo());
  d.saveBtn.addEventListener("click", () => ctl.save());
  d.acceptBtn.addEventListener("click", () => ctl.acceptConfident());
  d.sizeInput.addEventListener("input", () => ctl.setSize(Number(d.sizeInput.value)));
  d.fillSelect.addEventListener("change", () => ctl.fillModeChanged());
  d.baseSelect.addEventListener("change", () => ctl.setBase(d.baseSelect.value));
  d.cbToggle.addEventListener("change", () => ctl.colourblindChanged());
  d.thresholdInput.addEventListener("input", () => { d.thresholdLabel.textContent = Number(d.thresholdInput.value).toFixed(2); });
  setViewShortcuts(ctl.shortcuts());
}
