"""Unit tests of the frontend engine modules (frontend/js) in headless Chromium."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from PIL import Image

from .conftest import run


def test_brush_segment_wraps_across_the_seam(page) -> None:
    out = run(
        page,
        """
        const { LabelBuffer } = await m("labelbuffer");
        const b = new LabelBuffer(10, 20);
        const ch = b.segment(5.5, 19.5, 5.5, 20.5, 1, 3, null, "brush");
        return { set: [...b.data.keys()].filter((i) => b.data[i] === 3), rect: ch.rect,
                 n: ch.index.length, before: [...ch.before], tool: ch.tool };
    """,
    )
    cols = sorted({i % 20 for i in out["set"]})
    assert cols == [0, 18, 19] or cols == [0, 1, 18, 19]
    assert {i // 20 for i in out["set"]} <= {4, 5, 6}
    assert out["rect"] == {"r0": 4, "r1": 6, "c0": 0, "c1": 19}
    assert out["n"] == len(out["set"]) and set(out["before"]) == {255} and out["tool"] == "brush"


def test_small_brush_paints_exactly_the_pixel_under_it(page) -> None:
    out = run(
        page,
        """
        const { LabelBuffer } = await m("labelbuffer");
        const counts = [];
        for (const [r, c, rad] of [[5.5, 5.5, 0.5], [5.0, 5.0, 0.3], [5.9, 7.1, 0.5]]) {
          const b = new LabelBuffer(10, 10);
          b.segment(r, c, r, c, rad, 1, null, "brush");
          counts.push([...b.data.keys()].filter((i) => b.data[i] === 1));
        }
        return counts;
    """,
    )
    assert out == [[55], [55], [57]]


def test_locked_pixels_never_change(page) -> None:
    out = run(
        page,
        """
        const { LabelBuffer } = await m("labelbuffer");
        const b = new LabelBuffer(8, 8);
        const locked = new Uint8Array(64); locked[3 * 8 + 3] = 1;
        b.segment(3.5, 0, 3.5, 8, 2, 2, locked, "brush");
        b.flood(0, 0, 4, (s, i) => true, locked);
        return [b.data[27], b.data[0], b.data[63]];
    """,
    )
    assert out == [255, 4, 4]


def test_flood_fill_wraps_and_stays_in_its_region(page) -> None:
    out = run(
        page,
        """
        const { LabelBuffer } = await m("labelbuffer");
        const b = new LabelBuffer(4, 10);
        // a wall at column 5 splits rows into [0..4] and [6..9]; they join across the seam
        for (let r = 0; r < 4; r++) b.data[r * 10 + 5] = 7;
        const ch = b.flood(1, 8, 2, (s, i) => b.data[i] === b.data[s], null);
        const wall = [0, 1, 2, 3].map((r) => b.data[r * 10 + 5]);
        return { n: ch.index.length, wall, left: b.data[2] };
    """,
    )
    assert out == {"n": 36, "wall": [7, 7, 7, 7], "left": 2}


def test_polygon_fill_across_the_seam(page) -> None:
    out = run(
        page,
        """
        const { LabelBuffer } = await m("labelbuffer");
        const b = new LabelBuffer(10, 20);
        b.polygon([[2, 18], [2, 22], [6, 22], [6, 18]], 5, null);
        return [...b.data.keys()].filter((i) => b.data[i] === 5);
    """,
    )
    cells = {(i // 20, i % 20) for i in out}
    assert cells == {(r, c) for r in range(2, 6) for c in (18, 19, 0, 1)}


def test_history_undoes_a_whole_stroke_and_redo_replays_it(page) -> None:
    out = run(
        page,
        """
        const { LabelBuffer } = await m("labelbuffer");
        const { History } = await m("history");
        const b = new LabelBuffer(20, 20), h = new History();
        h.begin();
        for (let c = 2; c < 15; c++) h.add(b.segment(10, c, 10, c + 1, 2, 1, null, "brush"));
        h.add(b.segment(10, 5, 10, 6, 2, 2, null, "brush"));  // repaints part of the stroke
        const stroke = h.end();
        const painted = [...b.data];
        b.revert(h.undo());
        const afterUndo = b.data.every((v) => v === 255);
        b.replay(h.redo());
        const same = b.data.every((v, i) => v === painted[i]);
        b.revert(h.undo());
        h.add(b.segment(0, 0, 0, 1, 1, 3, null, "brush"));
        return { undoSteps: 1, afterUndo, same, redoCleared: h.redoStack.length === 0,
                 before: [...new Set(stroke.before)], tool: stroke.tool };
    """,
    )
    assert out["afterUndo"] and out["same"] and out["redoCleared"]
    assert out["before"] == [255] and out["tool"] == "brush"


def test_merge_theirs_then_mine_and_the_conflict_summary(page) -> None:
    out = run(
        page,
        """
        const { summariseConflict, mergeTheirsThenMine } = await m("merge");
        const base = Uint8Array.from([1, 1, 1, 1, 1]);
        const mine = Uint8Array.from([2, 1, 3, 4, 1]);
        const theirs = Uint8Array.from([1, 5, 3, 6, 1]);
        const s = summariseConflict(base, mine, theirs);
        const merged = [...mergeTheirsThenMine(base, mine, theirs)];
        return { s: [s.theirs, s.mine, s.overlap, [...s.diff]], merged };
    """,
    )
    assert out["s"] == [3, 3, 1, [2, 1, 1, 3, 0]]
    assert out["merged"] == [2, 5, 3, 4, 1]


def _png_b64(array: np.ndarray, mode: str, **save: object) -> str:
    """Pillow's PNG of a mask: mode L (greyscale) or P (palette indices = class ids)."""
    img = Image.fromarray(array, mode="L")
    if mode == "P":
        img = Image.frombytes("P", img.size, array.tobytes())
        img.putpalette([v for i in range(256) for v in (i, 255 - i, i // 2)])
    buf = io.BytesIO()
    img.save(buf, format="PNG", **save)
    return base64.b64encode(buf.getvalue()).decode()


@pytest.mark.parametrize("mode", ["L", "P"])
def test_png_masks_decode_exactly(page, mode: str) -> None:
    rng = np.random.default_rng(1)
    mask = rng.integers(0, 6, (37, 91)).astype(np.uint8)
    mask[5:20, 10:60] = 255
    out = run(
        page,
        """
        const { decodeGray8 } = await m("png");
        const bytes = Uint8Array.from(atob(arg), (c) => c.charCodeAt(0));
        const png = await decodeGray8(bytes.buffer);
        return { h: png.height, w: png.width, data: [...png.data] };
    """,
        _png_b64(mask, mode, optimize=True),
    )
    assert (out["h"], out["w"]) == mask.shape
    assert np.array_equal(np.array(out["data"], dtype=np.uint8).reshape(mask.shape), mask)


def test_png_masks_encoded_in_the_browser_read_back_exactly(page) -> None:
    out = run(
        page,
        """
        const { encodeGray8, decodeGray8 } = await m("png");
        const data = new Uint8Array(50 * 70);
        for (let i = 0; i < data.length; i++) data[i] = (i * 7) % 6 === 0 ? 255 : i % 5;
        const blob = await encodeGray8(data, 50, 70);
        const buf = await blob.arrayBuffer();
        const back = await decodeGray8(buf);
        const bin = String.fromCharCode(...new Uint8Array(buf));
        return { b64: btoa(bin), same: back.data.every((v, i) => v === data[i]), type: blob.type };
    """,
    )
    img = Image.open(io.BytesIO(base64.b64decode(out["b64"])))
    arr = np.asarray(img)
    i = np.arange(50 * 70)
    want = np.where((i * 7) % 6 == 0, 255, i % 5).astype(np.uint8).reshape(50, 70)
    assert img.mode == "L" and np.array_equal(arr, want)
    assert out["same"] and out["type"] == "image/png"


def test_npy_arrays_parse_with_their_dtype_and_shape(page) -> None:
    arrays = {
        "f4": np.linspace(-1, 1, 24, dtype=np.float32).reshape(4, 6),
        "u1": np.arange(12, dtype=np.uint8).reshape(3, 4),
        "i4": np.arange(-5, 5, dtype=np.int32).reshape(2, 5),
    }
    for name, a in arrays.items():
        buf = io.BytesIO()
        np.save(buf, a)
        out = run(
            page,
            """
            const { parseNpy } = await m("npy");
            const bytes = Uint8Array.from(atob(arg), (c) => c.charCodeAt(0));
            const a = parseNpy(bytes.buffer);
            return { shape: a.shape, data: [...a.data], kind: a.data.constructor.name };
        """,
            base64.b64encode(buf.getvalue()).decode(),
        )
        assert out["shape"] == list(a.shape), name
        assert np.allclose(np.array(out["data"]).reshape(a.shape), a), name


def test_sse_parser_handles_split_chunks(page) -> None:
    out = run(
        page,
        """
        const { parseSse } = await m("sse");
        let buf = "", events = [];
        const chunks = ["event: progress\\ndata: {\\"a\\"", ":1}\\nid: 1\\n\\n: keep-alive\\n\\n",
                        "event: end\\r\\ndata: x\\r\\n", "\\r\\n"];
        for (const chunk of chunks) {
          const r = parseSse(buf + chunk); buf = r.rest; events.push(...r.events);
        }
        return events;
    """,
    )
    assert out == [
        {"event": "progress", "data": '{"a":1}', "id": "1"},
        {"event": "end", "data": "x", "id": ""},
    ]


def test_viewport_zooms_to_the_cursor_and_pans_around_the_sphere(page) -> None:
    out = run(
        page,
        """
        const { Viewport } = await m("viewport");
        const vp = new Viewport(100, 400);
        vp.fit(800, 300);
        const at = vp.toGrid(300, 120);
        vp.zoomAt(3, 300, 120);
        const after = vp.toGrid(300, 120);
        const copies0 = vp.copies(800).length;
        for (let k = 0; k < 50; k++) vp.pan(997, 0);   // many turns round
        const xs = vp.copies(800);
        const period = 400 * vp.scale;
        const covers = xs[0] <= 0 && xs[xs.length - 1] + period >= 800;
        return { at, after, ox: vp.ox, period, covers, copies0 };
    """,
    )
    assert np.allclose(out["at"], out["after"])
    assert -out["period"] <= out["ox"] < 0 and out["covers"]


def test_effort_counts_active_time_without_long_pauses(page) -> None:
    out = run(
        page,
        """
        const { Effort } = await m("annotate/effort");
        let t = 0; const e = new Effort(() => t);
        e.touch(); t = 1000; e.record("brush", 40); t = 3000; e.record("fill", 100);
        t = 60000; e.touch();  // a long break does not count
        t = 61000; e.record("brush", 5);
        return e.peek();
    """,
    )
    assert out == {"tool": "fill,brush", "activeSeconds": 4.0, "pixels": 145}


def test_shortcut_names(page) -> None:
    out = run(
        page,
        """
        const { comboOf } = await m("keys");
        const k = (init) => comboOf(new KeyboardEvent("keydown", init));
        return [k({ key: "z", ctrlKey: true }), k({ key: "Z", ctrlKey: true, shiftKey: true }),
                k({ key: "?", shiftKey: true }), k({ key: "[" }), k({ key: " " }),
                k({ key: "F", shiftKey: true }), k({ key: "s", metaKey: true })];
    """,
    )
    assert out == ["ctrl+z", "ctrl+shift+z", "?", "[", "space", "shift+f", "ctrl+s"]


def test_dirty_rect_frames_draw_what_a_full_redraw_draws(page) -> None:
    """The renderer's partial redraw (cache + clipped live layers) equals a full composite."""
    out = run(
        page,
        """
        const { LabelBuffer } = await m("labelbuffer");
        const { Renderer, makeCanvas, packPalette, paintIds } = await m("renderer");
        const { Viewport } = await m("viewport");
        const H = 60, W = 160;
        const pal = packPalette([{ id: 1, color: "#ff0000" }, { id: 2, color: "#00ff00" }]);
        const base = makeCanvas(W, H), bctx = base.getContext("2d");
        for (let c = 0; c < W; c += 8) {
          bctx.fillStyle = `rgb(${c}, ${255 - c}, 90)`;
          bctx.fillRect(c, 0, 8, H);
        }
        const make = () => {
          const screen = makeCanvas(500, 240), labels = makeCanvas(W, H);
          const r = new Renderer(screen, H, W);
          r.setLayer("base", { canvas: base, opacity: 1, visible: true });
          r.setLayer("labels", { canvas: labels, opacity: 0.6, visible: true, live: true });
          return { screen, labels, r };
        };
        const vp = new Viewport(H, W);
        vp.scale = 2.37; vp.centreOn(30, 150, 500, 240);  // the seam is on screen
        const a = make(), b = make(), buf = new LabelBuffer(H, W);
        paintIds(a.labels, buf.data, pal); paintIds(b.labels, buf.data, pal);
        a.r.draw(vp); b.r.draw(vp);
        const strokes = [[20, 140, 35, 170, 1], [40, 10, 45, 60, 2], [5, 150, 50, 152, 2]];
        for (const [r0, c0, r1, c1, v] of strokes) {
          const ch = buf.segment(r0, c0, r1, c1, 3, v, null, "brush");
          paintIds(a.labels, buf.data, pal, ch.rect);
          a.r.drawRects(vp, [ch.rect]);
        }
        paintIds(b.labels, buf.data, pal);
        b.r.draw(vp);
        const pa = a.screen.getContext("2d").getImageData(0, 0, 500, 240).data;
        const pb = b.screen.getContext("2d").getImageData(0, 0, 500, 240).data;
        let diff = 0, painted = 0;
        for (let i = 0; i < pa.length; i += 4) {
          if (pa[i] !== pb[i] || pa[i + 1] !== pb[i + 1] || pa[i + 2] !== pb[i + 2]) diff++;
          if (pb[i] > 200 && pb[i + 1] < 150) painted++;
        }
        return { diff, painted };
    """,
    )
    assert out["painted"] > 500
    assert out["diff"] == 0
