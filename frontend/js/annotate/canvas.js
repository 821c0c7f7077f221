// @ts-check
/**
 * Pointer and wheel interaction on the annotate canvas: painting strokes (one undo step per
 * drag), fills, polygon / lasso / box shapes, the eyedropper, zoom to the cursor, pan (drag with
 * Space held or the middle button; horizontal panning wraps around), the hover readout, and the
 * overlay canvas that shows the brush, the shape being drawn and the review region.
 */

import { UNLABELLED } from "../labelbuffer.js";
import { FILL_CONFIRM_PIXELS } from "./tools.js";

/**
 * @typedef {Object} CanvasDeps
 * @property {HTMLCanvasElement} screen
 * @property {HTMLCanvasElement} overlay
 * @property {HTMLElement} stage
 * @property {import('../viewport.js').Viewport} vp
 * @property {import('../renderer.js').Renderer} renderer
 * @property {import('./tools.js').Painter} painter
 * @property {import('../history.js').History} history
 * @property {import('./effort.js').Effort} effort
 * @property {import('./layers.js').ScanLayers} layers
 * @property {(v: number) => string} classes class name of an id
 * @property {HTMLElement} readout
 * @property {(ch: import('../labelbuffer.js').Change|null) => void} onChange a part of an edit (repaint)
 * @property {() => void} onEdited an edit is complete (undo step, draft, autosave)
 * @property {(classId: number) => void} onPick
 */

/** @param {CanvasDeps} d */
export function attachCanvas(d) {
  const { screen, overlay, stage, vp, renderer, painter, history, effort, layers } = d;
  const W = vp.gridW;
  let spaceHeld = false;
  /** @type {null|{kind:"pan"|"stroke"|"lasso"|"box", x:number, y:number, r:number, c:number}} */
  let drag = null;
  /** @type {Array<[number, number]>} polygon / lasso vertices (grid, cols unwrapped) */
  let shape = [];
  /** @type {[number, number]|null} box corner */
  let boxStart = null;
  /** @type {[number, number]|null} cursor in screen px */
  let cursor = null;
  /** @type {import('../api.js').Region|null} */
  let region = null;

  function resize() {
    const w = Math.max(1, stage.clientWidth), hgt = Math.max(1, stage.clientHeight);
    if (screen.width === w && screen.height === hgt) return;
    const [row, col] = vp.toGrid(screen.width / 2, screen.height / 2);
    screen.width = overlay.width = w;
    screen.height = overlay.height = hgt;
    vp.centreOn(row - 0.5, col - 0.5, w, hgt);
    renderer.invalidate();
    renderer.draw(vp);
    drawOverlay();
  }
  const observer = new ResizeObserver(resize);
  observer.observe(stage);

  /** Fit the whole scan, or a region with some margin. @param {import('../api.js').Region|null} [r] */
  function fit(r = null) {
    const w = stage.clientWidth || screen.width, hgt = stage.clientHeight || screen.height;
    if (screen.width !== w || screen.height !== hgt) {
      screen.width = overlay.width = w;
      screen.height = overlay.height = hgt;
    }
    if (r) {
      const rw = r.col1 - r.col0, rh = r.row1 - r.row0;
      vp.scale = Math.min(64, Math.max(0.05, 0.6 * Math.min(w / rw, hgt / rh)));
      vp.centreOn((r.row0 + r.row1) / 2 - 0.5, (r.col0 + r.col1) / 2 - 0.5, w, hgt);
    } else vp.fit(w, hgt);
    renderer.invalidate();
    renderer.request(vp);
    drawOverlay();
  }

  /** @param {number} factor */
  function zoom(factor) {
    vp.zoomAt(factor, screen.width / 2, screen.height / 2);
    renderer.request(vp);
    drawOverlay();
  }

  /** @param {number} dx @param {number} dy */
  function pan(dx, dy) {
    vp.pan(dx, dy);
    renderer.request(vp);
    drawOverlay();
  }

  /** @param {boolean} on */
  function holdPan(on) {
    spaceHeld = on;
    screen.classList.toggle("panning", on);
  }

  function cancelShape() {
    shape = [];
    boxStart = null;
    if (drag && drag.kind !== "pan" && drag.kind !== "stroke") drag = null;
    drawOverlay();
  }

  function closeShape() {
    if (painter.tool !== "polygon" || shape.length < 3) return;
    const ch = painter.polygon(shape);
    shape = [];
    commit(ch);
  }

  /** A one-step edit (fill, shape, accept). @param {import('../labelbuffer.js').Change|null} ch */
  function commit(ch) {
    if (ch) {
      history.add(ch);
      d.onChange(ch);
      d.onEdited();
    }
    drawOverlay();
  }

  /** @param {PointerEvent|WheelEvent|MouseEvent} e @returns {[number, number]} */
  function local(e) {
    const rect = screen.getBoundingClientRect();
    return [e.clientX - rect.left, e.clientY - rect.top];
  }

  /** @param {PointerEvent} e */
  function down(e) {
    screen.focus();
    effort.touch();
    const [x, y] = local(e);
    const [r, c] = vp.toGrid(x, y);
    screen.setPointerCapture(e.pointerId);
    if (e.button === 1 || spaceHeld) { drag = { kind: "pan", x, y, r, c }; return; }
    if (e.button !== 0) return;
    if (e.altKey || painter.tool === "picker") {
      const v = painter.pick(r, c);
      if (v !== null) d.onPick(v);
      return;
    }
    switch (painter.tool) {
      case "brush":
      case "eraser":
        if (!painter.inside(r, c)) return;
        history.begin();
        drag = { kind: "stroke", x, y, r, c };
        part(painter.segment(r, c, r, c));
        break;
      case "fill": {
        const ch = painter.fill(r, c);
        if (ch && ch.index.length > FILL_CONFIRM_PIXELS
          && !window.confirm(`This fill changes ${ch.index.length.toLocaleString()} pixels. Fill them?`)) {
          painter.buffer.revert(ch);  // not drawn yet: nothing else to undo
          break;
        }
        commit(ch);
        break;
      }
      case "lasso":
        drag = { kind: "lasso", x, y, r, c };
        shape = [[r, c]];
        break;
      case "accept":
        drag = { kind: "box", x, y, r, c };
        boxStart = [r, c];
        break;
      case "polygon":
        if (e.detail >= 2) { closeShape(); return; }
        shape.push([r, c]);
        drawOverlay();
        break;
    }
  }

  /** @param {import('../labelbuffer.js').Change|null} ch */
  function part(ch) {
    if (!ch) return;
    history.add(ch);
    d.onChange(ch);
  }

  /** @param {PointerEvent} e */
  function move(e) {
    const [x, y] = local(e);
    cursor = [x, y];
    const [r, c] = vp.toGrid(x, y);
    showReadout(r, c);
    if (drag) {
      effort.touch();
      if (drag.kind === "pan") {
        vp.pan(x - drag.x, y - drag.y);
        drag.x = x;
        drag.y = y;
        renderer.request(vp);
      } else if (drag.kind === "stroke") {
        // coalesced events: every sample of a fast stroke, not only the last
        const samples = typeof e.getCoalescedEvents === "function" ? e.getCoalescedEvents() : [];
        for (const s of samples.length ? samples : [e]) {
          const [sx, sy] = local(s);
          const [sr, sc] = vp.toGrid(sx, sy);
          part(painter.segment(drag.r, drag.c, sr, sc));
          drag.r = sr;
          drag.c = sc;
        }
      } else if (drag.kind === "lasso") {
        const last = shape[shape.length - 1];
        if (!last || Math.hypot(last[0] - r, last[1] - c) * vp.scale >= 3) shape.push([r, c]);
      }
    }
    drawOverlay();
  }

  /** @param {PointerEvent} e */
  function up(e) {
    if (!drag) return;
    const [x, y] = local(e);
    const [r, c] = vp.toGrid(x, y);
    const kind = drag.kind;
    drag = null;
    if (kind === "stroke") {
      if (history.end()) d.onEdited();
    } else if (kind === "lasso") {
      const pts = shape;
      shape = [];
      commit(pts.length >= 3 ? painter.polygon(pts) : null);
    } else if (kind === "box" && boxStart) {
      const [r0, c0] = boxStart;
      boxStart = null;
      commit(painter.acceptBox(r0, c0, r, c));
    }
    drawOverlay();
  }

  /** @param {WheelEvent} e */
  function wheel(e) {
    e.preventDefault();
    effort.touch();
    const [x, y] = local(e);
    const unit = e.deltaMode === 1 ? 40 : e.deltaMode === 2 ? 400 : 1;
    vp.zoomAt(Math.exp(-e.deltaY * unit * 0.0015), x, y);
    renderer.request(vp);
    drawOverlay();
  }

  /** @param {number} row @param {number} col */
  function showReadout(row, col) {
    const ro = d.readout;
    if (!painter.inside(row, col)) { ro.replaceChildren(); return; }
    const i = painter.index(row, col);
    const r = Math.floor(row), c = ((Math.floor(col) % W) + W) % W;
    /** @type {Array<[string, string]>} */
    const rows = [["pixel", `row ${r}, col ${c}`]];
    const v = painter.buffer.data[i];
    rows.push(["class", v === UNLABELLED ? "unlabelled" : d.classes(v)]);
    if (layers.pseudo) {
      const conf = layers.confidence ? ` (confidence ${layers.confidence[i].toFixed(2)})` : "";
      rows.push(["pseudo-label", `${d.classes(layers.pseudo[i])}${conf}`]);
    }
    if (layers.mi) rows.push(["MI", layers.mi[i].toFixed(3)]);
    if (layers.entropy) rows.push(["total uncertainty", layers.entropy[i].toFixed(3)]);
    if (layers.gt) rows.push(["ground truth", d.classes(layers.gt[i])]);
    if (layers.range) rows.push(["range", layers.range[i] > 0 ? `${layers.range[i].toFixed(2)} m` : "—"]);
    if (layers.density) rows.push(["points", String(layers.density[i])]);
    ro.replaceChildren(...rows.flatMap(([k, val]) => {
      const dt = document.createElement("dt"), dd = document.createElement("dd");
      dt.textContent = k;
      dd.textContent = val;
      dd.dataset.key = k;
      return [dt, dd];
    }));
  }

  /** The brush outline, the shape being drawn and the review region. */
  function drawOverlay() {
    const ctx = /** @type {CanvasRenderingContext2D} */ (overlay.getContext("2d"));
    ctx.clearRect(0, 0, overlay.width, overlay.height);
    ctx.lineWidth = 1.5;
    if (region) {
      ctx.strokeStyle = "#ffd400";
      ctx.setLineDash([6, 4]);
      for (const x0 of vp.copies(overlay.width)) {
        ctx.strokeRect(x0 + region.col0 * vp.scale, vp.oy + region.row0 * vp.scale,
          (region.col1 - region.col0) * vp.scale, (region.row1 - region.row0) * vp.scale);
      }
      ctx.setLineDash([]);
    }
    if (shape.length) {
      ctx.strokeStyle = "#fff";
      ctx.beginPath();
      shape.forEach(([r, c], k) => {
        const [x, y] = vp.toScreen(r, c);
        if (k) ctx.lineTo(x, y); else ctx.moveTo(x, y);
      });
      if (cursor && painter.tool === "polygon") ctx.lineTo(cursor[0], cursor[1]);
      ctx.stroke();
    }
    if (boxStart && cursor) {
      const [x0, y0] = vp.toScreen(boxStart[0], boxStart[1]);
      ctx.strokeStyle = "#7CFC00";
      ctx.strokeRect(x0, y0, cursor[0] - x0, cursor[1] - y0);
    }
    if (cursor && (painter.tool === "brush" || painter.tool === "eraser") && !spaceHeld) {
      ctx.strokeStyle = painter.tool === "eraser" ? "#fff" : "#000";
      ctx.beginPath();
      ctx.arc(cursor[0], cursor[1], Math.max(1, painter.radius * vp.scale), 0, 2 * Math.PI);
      ctx.stroke();
      ctx.strokeStyle = "#fff";
      ctx.setLineDash([3, 3]);
      ctx.stroke();
      ctx.setLineDash([]);
    }
  }

  /** @param {KeyboardEvent} e */
  const keyup = (e) => { if (e.key === " ") holdPan(false); };
  const leave = () => { cursor = null; drawOverlay(); };
  const noMenu = (/** @type {Event} */ e) => e.preventDefault();
  screen.addEventListener("pointerdown", down);
  screen.addEventListener("pointermove", move);
  screen.addEventListener("pointerup", up);
  screen.addEventListener("pointercancel", up);
  screen.addEventListener("pointerleave", leave);
  screen.addEventListener("wheel", wheel, { passive: false });
  screen.addEventListener("contextmenu", noMenu);
  window.addEventListener("keyup", keyup);
  window.addEventListener("blur", () => holdPan(false));

  return {
    drawOverlay, cancelShape, closeShape, fit, zoom, pan, holdPan,
    /** @param {import('../api.js').Region|null} r */
    setRegion(r) { region = r; drawOverlay(); },
    detach() {
      observer.disconnect();
      window.removeEventListener("keyup", keyup);
    },
  };
}
