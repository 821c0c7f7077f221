"""Frontend benchmark: brush-stroke frame time in headless Chromium on the real engine modules.

Each frame of a scripted stroke is one brush segment (``LabelBuffer.segment``), the label layer
repainted and the canvas composited (base + pseudo-label + labels + uncertainty); the baseline in
the same run repaints the whole label layer every frame (``putImageData`` of the grid) instead of
the dirty rectangle. Optionally, with a running server, the time from opening a scan in the app to
its first full render. Also the browser harness the frontend tests use: a static file server on
loopback and the Chromium launch that works on these machines.
"""

from __future__ import annotations

import functools
import statistics
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

FRONTEND_DIR = Path(__file__).resolve().parents[2] / "frontend"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]
GRIDS = [(540, 1440), (1800, 3600)]  # 0.25° and 0.1° spherical grids
GOALS_MS = {(540, 1440): 8.0, (1800, 3600): 16.0}
MODES = ("dirty", "full-composite", "full")  # the app; baselines: naive composite, + full repaint


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (stdlib signature)
        pass

    def end_headers(self) -> None:
        self.send_header("Cache-Control", "no-store")
        super().end_headers()


@contextmanager
def static_server(root: Path = FRONTEND_DIR) -> Iterator[str]:
    """Serve ``root`` on 127.0.0.1 (a free port) in a thread; yields the base URL."""
    handler = functools.partial(_QuietHandler, directory=str(root))
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()


def launch_chromium(playwright: Any) -> Any:
    """Headless Debian Chromium as Playwright drives it here (never ``playwright install``)."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def _summary(frames: list[float]) -> dict[str, float]:
    ordered = sorted(frames)
    return {
        "mean_ms": statistics.fmean(frames),
        "median_ms": statistics.median(frames),
        "p95_ms": ordered[min(len(ordered) - 1, round(0.95 * (len(ordered) - 1)))],
        "max_ms": ordered[-1],
    }


def stroke_frames(
    page: Any, *, height: int, width: int, mode: str, segments: int, radius: float, zoom: float
) -> dict[str, Any]:
    """Run one scripted stroke in the loaded bench page; per-frame statistics in ms."""
    out = page.evaluate(
        "opts => window.strokeBench(opts)",
        {
            "height": height,
            "width": width,
            "segments": segments,
            "radius": radius,
            "mode": mode,
            "zoom": zoom,
        },
    )
    return {
        **_summary(out["frames"]),
        "segment_mean_ms": statistics.fmean(out["segmentMs"]),
        "pixels_changed": out["pixelsChanged"],
    }


def run_stroke_bench(
    *, segments: int = 200, radius: float = 8.0, zooms: tuple[float, ...] = (0.0, 4.0)
) -> list[dict[str, Any]]:
    """Dirty-rect and full-repaint strokes on each grid, at fit (zoom 0) and zoomed in."""
    from playwright.sync_api import sync_playwright

    rows = []
    with static_server() as base, sync_playwright() as p:
        browser = launch_chromium(p)
        try:
            for height, width in GRIDS:
                for zoom in zooms:
                    for mode in MODES:
                        page = browser.new_page(viewport={"width": 1280, "height": 720})
                        page.goto(f"{base}/bench/stroke.html")
                        page.wait_for_function("window.benchReady === true")
                        stats = stroke_frames(
                            page,
                            height=height,
                            width=width,
                            mode=mode,
                            segments=segments,
                            radius=radius,
                            zoom=zoom,
                        )
                        page.close()
                        rows.append({"grid": [height, width], "zoom": zoom, "mode": mode, **stats})
        finally:
            browser.close()
    return rows


def first_render(
    base_url: str, *, username: str, password: str, scan_id: int, repeat: int = 3
) -> dict[str, Any]:
    """Open ``#/scan/<id>`` in the served app (logged in) until its first full render, in ms.

    The app marks ``window.__firstRenderMs`` (navigation to the first composite with every
    visible layer loaded) when the annotate view has drawn.
    """
    from playwright.sync_api import sync_playwright

    runs = []
    with sync_playwright() as p:
        browser = launch_chromium(p)
        try:
            context = browser.new_context(viewport={"width": 1280, "height": 720})
            page = context.new_page()
            page.goto(f"{base_url}/#/login")
            page.fill("#login-user", username)
            page.fill("#login-password", password)
            page.click("#login-submit")
            page.wait_for_selector("[data-view=projects]")
            for _ in range(repeat):
                page.goto(f"{base_url}/#/projects")
                page.wait_for_selector("[data-view=projects]")
                page.evaluate("window.__firstRenderMs = undefined")
                page.evaluate(f"location.hash = '#/scan/{scan_id}'")
                page.wait_for_function("window.__firstRenderMs !== undefined", timeout=60_000)
                runs.append(float(page.evaluate("window.__firstRenderMs")))
        finally:
            browser.close()
    return {"runs_ms": runs, "median_ms": statistics.median(runs)}
