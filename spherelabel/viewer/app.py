"""The 3D viewer: a viser app showing a scan coloured by any layer, and its virtual sphere.

GUI (viser's side panel): scan, colour layer, point size, display budget (large clouds are
subsampled with a fixed seed; the count shown is in the "Shown" text), cloud on/off, class
visibility toggles (they filter by the shown label layer, else by the current labels), and the
virtual sphere (on/off, angular step, radius). Slow layers (the back-projected and the refined
labels: Stage 3 takes seconds on a large scan) are computed in a background thread, one at a time;
the "Layer status" text says which is computing, and the cloud is redrawn when it is ready, so the
GUI stays responsive meanwhile.

2D↔3D linking for the server: ``highlight_region`` draws the points of a pixel mask or pixel box in
a highlight colour; a click in the scene picks the displayed point nearest to the click ray and
calls ``on_pick(Pick)`` with its pixel (row, col).

The scene is in the scanner frame (origin = scanner, +z up). viser is imported here only.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ConfigError
from ..spheres import SphereParams, virtual_sphere
from .source import ViewerScan, ViewerSource

if TYPE_CHECKING:
    import viser

HIGHLIGHT_RGB = (255, 0, 255)
DEFAULT_MAX_POINTS = 500_000
LABEL_PREFERENCE = ("current labels", "refined labels", "ground truth", "pseudo-label")
"""Which label layer filters class visibility when the cloud is coloured by a pixel layer."""


@dataclass(frozen=True)
class Pick:
    """A picked point: its index in the scan and its pixel (row, col; -1 outside the grid)."""

    scan: str
    index: int
    row: int
    col: int


def region_points(
    pixel: np.ndarray, mask: np.ndarray | None = None, bbox: tuple[int, int, int, int] | None = None
) -> np.ndarray:
    """Indices of the points whose pixel lies in ``mask`` (H, W) bool or in ``bbox``.

    ``bbox`` = (row_min, col_min, row_max, col_max), half-open; col_min > col_max wraps around
    the azimuth (the box crosses column 0).
    """
    row, col = pixel[:, 0], pixel[:, 1]
    inside = row >= 0
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        hit = np.zeros(len(pixel), dtype=bool)
        hit[inside] = mask[row[inside], col[inside]]
        return np.flatnonzero(hit)
    if bbox is None:
        raise ConfigError("highlight_region needs a pixel mask or a bbox")
    r0, c0, r1, c1 = bbox
    in_rows = (row >= r0) & (row < r1)
    in_cols = (col >= c0) & (col < c1) if c0 <= c1 else (col >= c0) | (col < c1)
    return np.flatnonzero(inside & in_rows & in_cols)


def nearest_to_ray(
    points: np.ndarray,
    origin: np.ndarray,
    direction: np.ndarray,
    max_angle_deg: float,
    radius: float = 0.0,
) -> int | None:
    """Index of the point of (M, 3) ``points`` a click ray hits, or None.

    The front-most point within ``radius`` (m, the drawn point size) of the ray wins, as it hides
    those behind it; failing that, the point closest in angle, within ``max_angle_deg``.
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / max(float(np.linalg.norm(d)), 1e-12)
    rel = points.astype(np.float64) - np.asarray(origin, dtype=np.float64)
    along = rel @ d
    perp = np.linalg.norm(rel - along[:, None] * d, axis=1)
    front = along > 0
    touched = np.flatnonzero(front & (perp <= radius))
    if len(touched):
        return int(touched[np.argmin(along[touched])])
    angle = np.where(front, np.arctan2(perp, along), np.inf)
    if len(angle) == 0:
        return None
    best = int(np.argmin(angle))
    return best if angle[best] <= math.radians(max_angle_deg) else None


class ViewerApp:
    """The viewer on a viser server (one scene shared by every connected browser).

    Args:
        source: where scans come from.
        server: a running ``viser.ViserServer`` (tests pass one on a free port); else one is
            started on ``host``:``port``.
        scan: scan to show first (default: the first one).
        max_points: display budget; larger clouds are subsampled.
        on_pick: called with a ``Pick`` when a click in the scene hits a point.
    """

    def __init__(
        self,
        source: ViewerSource,
        *,
        server: viser.ViserServer | None = None,
        host: str = "127.0.0.1",
        port: int = 8080,
        scan: str | None = None,
        max_points: int = DEFAULT_MAX_POINTS,
        on_pick: Callable[[Pick], None] | None = None,
    ) -> None:
        import viser

        names = source.scans()
        if not names:
            raise ConfigError("the viewer source offers no scan")
        if scan is not None and scan not in names:
            raise ConfigError(f"no scan named {scan!r}", hint=", ".join(names))
        self.source = source
        self.server = server or viser.ViserServer(host=host, port=port, verbose=False)
        self.on_pick = on_pick
        self._lock = threading.RLock()
        self.view: ViewerScan | None = None
        self.shown = np.zeros(0, dtype=np.int64)
        self.cloud: Any = None
        self.highlight: Any = None
        self.sphere: Any = None
        self.last_pick: Pick | None = None
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viewer-layer")
        self._pending: dict[tuple[int, str], Future[None]] = {}
        self._failed: dict[tuple[int, str], str] = {}
        self.server.scene.set_up_direction("+z")
        gui: Any = self.server.gui  # handles typed Any: viser's value setters confuse mypy
        self.scan_dd = gui.add_dropdown("Scan", names, initial_value=scan or names[0])
        self.layer_dd = gui.add_dropdown("Colour by", ["(none)"])
        self.point_size = gui.add_slider(
            "Point size", min=0.001, max=0.2, step=0.001, initial_value=0.02
        )
        self.budget = gui.add_number("Max points", initial_value=max_points, min=1000, step=1000)
        self.show_cloud = gui.add_checkbox("Show cloud", True)
        self.status = gui.add_text("Shown", initial_value="", disabled=True)
        self.layer_status = gui.add_text("Layer status", initial_value="", disabled=True)
        self.picked = gui.add_text("Picked pixel", initial_value="", disabled=True)
        with gui.add_folder("Virtual sphere"):
            self.sphere_on = gui.add_checkbox("Show sphere", False)
            self.sphere_step = gui.add_slider(
                "Step (°)", min=0.25, max=5.0, step=0.05, initial_value=1.0
            )
            self.sphere_radius = gui.add_slider(
                "Radius (m)", min=0.1, max=20.0, step=0.1, initial_value=1.0
            )
            self.sphere_info = gui.add_text("Sphere points", initial_value="", disabled=True)
        self.class_folder = gui.add_folder("Classes")
        self.class_boxes: dict[int, Any] = {}
        self._quiet = False  # True while select() rebuilds the GUI: callbacks wait for it
        self._on(self.scan_dd, lambda: self.select(self.scan_dd.value))
        for redraw in (self.layer_dd, self.budget, self.show_cloud):
            self._on(redraw, self.refresh)
        self._on(self.point_size, self._set_point_size)
        for sphere_input in (self.sphere_on, self.sphere_step, self.sphere_radius):
            self._on(sphere_input, self.refresh_sphere)
        self.server.scene.on_click()(self._on_click)
        self.select(self.scan_dd.value)

    def _on(self, handle: Any, action: Callable[[], None]) -> None:
        handle.on_update(lambda _: None if self._quiet else action())

    # --- scan and layers -------------------------------------------------------------------
    def select(self, name: str) -> None:
        """Load and show scan ``name`` (also what the scan dropdown does)."""
        with self._lock:
            view = self.source.load(name)
            self._quiet = True
            try:
                self.view = view
                self.scan_dd.value = name
                layers = view.layer_names or ["(none)"]
                self.layer_dd.options = layers
                self.layer_dd.value = next((n for n in LABEL_PREFERENCE if n in layers), layers[0])
                self._order = np.random.default_rng(0).permutation(len(view.xyz))
                self._build_class_boxes()
                self.clear_highlight()
            finally:
                self._quiet = False
            self.refresh()
            self._frame_camera()

    def _frame_camera(self) -> None:
        """Look at the scan from above and to the side, far enough to see most of it."""
        assert self.view is not None
        finite = self.view.xyz[np.isfinite(self.view.xyz).all(axis=1)]
        if not len(finite):
            return
        lo, hi = np.percentile(finite, [5, 95], axis=0)
        centre = (lo + hi) / 2
        reach = float(max(np.max(hi - lo), 1.0))
        position = centre + np.array([-0.8, -0.8, 0.6]) * reach
        self.server.initial_camera.position = tuple(position)
        self.server.initial_camera.look_at = tuple(centre)
        for client in self.server.get_clients().values():
            client.camera.position = tuple(position)
            client.camera.look_at = tuple(centre)

    def _build_class_boxes(self) -> None:
        for old in self.class_boxes.values():
            old.remove()
        self.class_boxes = {}
        assert self.view is not None
        with self.class_folder:
            for cls in sorted(self.view.schema.classes, key=lambda c: c.id):
                box = self.server.gui.add_checkbox(cls.name, True)
                self._on(box, self.refresh)
                self.class_boxes[cls.id] = box

    # --- background layers -----------------------------------------------------------------
    def layer_ready(self, layer: str) -> bool:
        """True when ``layer`` of the shown scan can be drawn now; otherwise its computation is
        queued on the background thread (once) and the cloud is redrawn when it is done."""
        view = self.view
        assert view is not None
        if view.is_ready(layer):
            return True
        key = (id(view), layer)
        if key not in self._pending and key not in self._failed:
            self.layer_status.value = f"{layer}: computing in the background…"
            self._pending[key] = self._executor.submit(self._compute, view, layer)
        return False

    def _compute(self, view: ViewerScan, layer: str) -> None:
        """Background thread: compute a slow layer, then redraw if it is still what is shown."""
        key, t0 = (id(view), layer), time.perf_counter()
        try:
            view.compute(layer)
        except Exception as exc:  # shown in the GUI; the viewer keeps running
            with self._lock:
                self._failed[key] = str(exc)
                self._pending.pop(key, None)
                self.layer_status.value = f"{layer}: failed ({exc})"
            return
        with self._lock:
            self._pending.pop(key, None)
            self.layer_status.value = f"{layer}: ready ({time.perf_counter() - t0:.1f} s)"
            if self.view is view:
                self.refresh()

    def wait_layers(self, timeout: float | None = None) -> bool:
        """Block until no layer is computing (tests, scripts); False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._lock:
                pending = list(self._pending.values())
            if not pending:
                return True
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return False
            wait_futures(pending, timeout=left)

    def _filter_labels(self) -> np.ndarray | None:
        view = self.view
        assert view is not None
        layer = self.layer_dd.value
        if view.is_label_layer(layer):
            return view.labels(layer) if self.layer_ready(layer) else None
        name = next(
            (n for n in LABEL_PREFERENCE if view.is_label_layer(n) and view.is_ready(n)), None
        )
        return None if name is None else view.labels(name)

    def visible_mask(self) -> np.ndarray:
        """(N,) bool points whose class is ticked (unlabelled points always show)."""
        assert self.view is not None
        labels = self._filter_labels()
        if labels is None:
            return np.ones(len(self.view.xyz), dtype=bool)
        shown = np.ones(256, dtype=bool)
        for cid, box in self.class_boxes.items():
            shown[cid] = bool(box.value)
        return shown[labels]

    def refresh(self) -> None:
        """Redraw the cloud (layer, class filter, budget) and the sphere."""
        with self._lock:
            view = self.view
            assert view is not None
            visible = self.visible_mask()
            order = self._order[visible[self._order]]
            budget = max(int(self.budget.value), 1)
            self.shown = np.sort(order[:budget])
            layer = self.layer_dd.value
            ready = layer in view.layer_names and self.layer_ready(layer)
            colors = (
                view.point_colors(layer)[self.shown]
                if ready
                else np.full((len(self.shown), 3), 200, np.uint8)
            )
            self.cloud = self.server.scene.add_point_cloud(
                "/scan",
                points=view.xyz[self.shown],
                colors=colors,
                point_size=float(self.point_size.value),
                point_shape="circle",
                visible=bool(self.show_cloud.value),
            )
            n, v = len(view.xyz), int(visible.sum())
            sub = f" (subsampled from {v:,} visible)" if len(self.shown) < v else ""
            wait = "" if ready or layer not in view.layer_names else f"; {layer} computing…"
            self.status.value = f"{len(self.shown):,} of {n:,} points{sub}{wait}"
            self.refresh_sphere()

    def _set_point_size(self) -> None:
        with self._lock:
            size = float(self.point_size.value)
            for handle in (self.cloud, self.highlight):
                if handle is not None:
                    handle.point_size = size if handle is self.cloud else size * 1.5

    # --- virtual sphere --------------------------------------------------------------------
    def refresh_sphere(self) -> None:
        """Show or hide the virtual sphere of the current layer at the chosen step and radius."""
        with self._lock:
            view = self.view
            assert view is not None
            layer = self.layer_dd.value
            if not self.sphere_on.value or layer not in view.layer_names:
                if self.sphere is not None:
                    self.sphere.visible = False
                self.sphere_info.value = ""
                return
            if not self.layer_ready(layer):  # redrawn when the layer is ready
                if self.sphere is not None:
                    self.sphere.visible = False
                self.sphere_info.value = f"waiting for {layer}…"
                return
            params = SphereParams(
                step_deg=float(self.sphere_step.value),
                radius_m=float(self.sphere_radius.value),
                zenith_min_deg=view.grid.zenith_min_deg,
                zenith_max_deg=view.grid.zenith_max_deg,
            )
            sphere = virtual_sphere(
                view.pixel_image(self.layer_dd.value), view.valid, view.grid, params
            )
            self.sphere = self.server.scene.add_point_cloud(
                "/sphere",
                points=sphere.xyz,
                colors=sphere.colors,
                point_size=params.radius_m * math.radians(params.step_deg),
                point_shape="circle",
            )
            info = sphere.summary(len(view.xyz))
            self.sphere_info.value = (
                f"{info['sphere_points']:,} of {info['grid_points']:,} grid points; "
                f"scan/sphere = {info['size_ratio']:.1f}×"
            )

    # --- 2D <-> 3D linking -----------------------------------------------------------------
    def highlight_region(
        self,
        scan: str | None = None,
        mask: np.ndarray | None = None,
        bbox: tuple[int, int, int, int] | None = None,
    ) -> int:
        """Draw the points of a pixel ``mask`` (H, W) bool or ``bbox`` in the highlight colour.

        ``scan`` switches to that scan first (default: the one shown); ``bbox`` is (row_min,
        col_min, row_max, col_max), half-open, wrapping in azimuth when col_min > col_max.
        Returns the number of points in the region (drawn up to the display budget).
        """
        if scan is not None and (self.view is None or self.view.name != scan):
            self.select(scan)
        with self._lock:
            view = self.view
            assert view is not None
            idx = region_points(view.pixel, mask, bbox)
            budget = max(int(self.budget.value), 1)
            drawn = (
                idx
                if len(idx) <= budget
                else idx[np.random.default_rng(0).permutation(len(idx))[:budget]]
            )
            self.highlight = self.server.scene.add_point_cloud(
                "/highlight",
                points=view.xyz[np.sort(drawn)],
                colors=HIGHLIGHT_RGB,
                point_size=float(self.point_size.value) * 1.5,
                point_shape="circle",
            )
            return len(idx)

    def clear_highlight(self) -> None:
        with self._lock:
            if self.highlight is not None:
                self.highlight.remove()
                self.highlight = None

    def pick(
        self,
        origin: tuple[float, float, float],
        direction: tuple[float, float, float],
        *,
        max_angle_deg: float = 1.0,
    ) -> Pick | None:
        """The displayed point nearest to a ray (scene frame) and its pixel; calls ``on_pick``."""
        with self._lock:
            view = self.view
            assert view is not None
            if not len(self.shown):
                return None
            hit = nearest_to_ray(
                view.xyz[self.shown],
                np.asarray(origin),
                np.asarray(direction),
                max_angle_deg,
                radius=float(self.point_size.value) / 2,
            )
            if hit is None:
                return None
            index = int(self.shown[hit])
            row, col = (int(v) for v in view.pixel[index])
            self.last_pick = Pick(view.name, index, row, col)
            self.picked.value = f"({row}, {col}) point {index:,}"
        if self.on_pick is not None:
            self.on_pick(self.last_pick)
        return self.last_pick

    def _on_click(self, event: Any) -> None:
        self.pick(event.ray_origin, event.ray_direction)

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
        self.server.stop()
