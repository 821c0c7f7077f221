"""The viser viewer driven in-process: the scene and GUI it holds after each interaction."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spherelabel.projection import GridParams, project
from spherelabel.schemas import load_schema
from spherelabel.spheres import SphereParams
from spherelabel.viewer.app import Pick, ViewerApp, nearest_to_ray, region_points
from spherelabel.viewer.source import FolderSource, ViewerScan, ViewerSource

from .test_export import make_projected

viser = pytest.importorskip("viser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class MemorySource:
    """A ViewerSource from arrays: what a storage-backed source implements too."""

    def __init__(self, n: int = 30_000) -> None:
        rng = np.random.default_rng(0)
        self.xyz = (rng.normal(size=(n, 3)) * [8, 8, 2]).astype(np.float32)
        self.grid = GridParams(step_v_deg=2.0, step_h_deg=2.0)
        self.proj = project(self.xyz, self.grid)
        self.labels = np.where(self.xyz[:, 2] > 0, 3, 1).astype(
            np.uint8
        )  # canopy above, ground below

    def scans(self) -> list[str]:
        return ["memory"]

    def load(self, name: str) -> ViewerScan:
        view = ViewerScan(
            name, self.xyz, self.proj.pixel, self.proj.winner, self.grid, load_schema("mangrove3d")
        )
        view.label_layers["ground truth"] = lambda: self.labels
        image = np.zeros((*self.grid.shape, 3), np.uint8)
        image[..., 0] = 200
        view.pixel_layers["IRZ"] = lambda: image
        return view


@pytest.fixture
def server() -> Iterator[Any]:
    srv = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield srv
    srv.stop()


def test_memory_source_scene_gui_and_linking(server: Any) -> None:
    mem = MemorySource()
    source: ViewerSource = mem  # the protocol a storage-backed source implements too
    picks: list[Pick] = []
    app = ViewerApp(source, server=server, max_points=10_000, on_pick=picks.append)
    n = len(mem.xyz)
    # subsampled to the budget, count shown
    assert len(app.cloud.points) == 10_000 and app.cloud.visible
    assert app.status.value == f"10,000 of {n:,} points (subsampled from {n:,} visible)"
    palette = load_schema("mangrove3d").palette()
    assert np.array_equal(app.cloud.colors, palette[mem.labels[app.shown]])
    assert np.allclose(app.cloud.points, mem.xyz[app.shown], atol=0.02)  # float16 on the wire
    # point size and budget
    app.point_size.value = 0.05
    assert app.cloud.point_size == pytest.approx(0.05)
    app.budget.value = 50_000
    assert len(app.cloud.points) == n and app.status.value == f"{n:,} of {n:,} points"
    # class visibility: untick canopy -> only ground left
    app.class_boxes[3].value = False
    assert len(app.cloud.points) == np.count_nonzero(mem.labels == 1)
    assert np.all(mem.labels[app.shown] == 1)
    app.class_boxes[3].value = True
    # colour by a pixel layer: red wherever a point is on the grid
    app.layer_dd.value = "IRZ"
    inside = mem.proj.inside[app.shown]
    assert np.all(app.cloud.colors[inside] == [200, 0, 0])
    # virtual sphere on, then a coarser step
    app.sphere_on.value = True
    assert app.sphere is not None and app.sphere.visible
    first = len(app.sphere.points)
    assert 0 < first <= SphereParams(step_deg=1.0).count
    assert "scan/sphere" in app.sphere_info.value
    app.sphere_step.value = 3.0
    assert len(app.sphere.points) < first
    assert len(app.sphere.points) <= SphereParams(step_deg=3.0).count
    app.sphere_on.value = False
    assert not app.sphere.visible
    # 2D -> 3D: highlight a pixel box
    count = app.highlight_region("memory", bbox=(20, 0, 40, 30))
    expected = region_points(mem.proj.pixel, bbox=(20, 0, 40, 30))
    assert count == len(expected) > 0 and len(app.highlight.points) == count
    assert np.all(app.highlight.colors == [255, 0, 255])
    mask = np.zeros(mem.grid.shape, bool)
    mask[30, 5] = True
    assert app.highlight_region(mask=mask) == np.count_nonzero(
        np.all(mem.proj.pixel == [30, 5], axis=1)
    )
    app.clear_highlight()
    assert app.highlight is None
    # 3D -> 2D: a click ray from above toward a displayed point reports its pixel
    target = int(app.shown[123])
    origin = mem.xyz[target] + np.array([0.0, 0.0, 30.0], np.float32)
    pick = app.pick(tuple(origin), (0.0, 0.0, -1.0))
    assert pick is not None and picks == [pick]
    assert (pick.row, pick.col) == tuple(mem.proj.pixel[pick.index])
    assert np.linalg.norm(mem.xyz[pick.index, :2] - mem.xyz[target, :2]) < 0.05
    assert app.picked.value.startswith(f"({pick.row}, {pick.col})")
    assert app.pick((0.0, 0.0, 100.0), (0.0, 0.0, 1.0)) is None  # pointing away from everything


def test_slow_layers_compute_in_the_background(server: Any) -> None:
    """A slow label layer (Stage 3) never runs in a GUI callback: the GUI answers meanwhile."""
    import threading

    mem = MemorySource(5_000)
    release = threading.Event()
    started = threading.Event()

    class SlowSource(MemorySource):
        def load(self, name: str) -> ViewerScan:
            view = MemorySource.load(mem, name)

            def refined() -> np.ndarray:
                started.set()
                assert release.wait(30)
                return np.full(len(mem.xyz), 5, np.uint8)

            view.label_layers["refined labels"] = refined
            view.background = {"refined labels"}
            return view

    app = ViewerApp(SlowSource(5_000), server=server, max_points=10_000)
    app.layer_dd.value = "refined labels"  # returns at once: the layer is queued
    assert started.wait(10)
    assert "refined labels computing" in app.status.value
    assert app.layer_status.value == "refined labels: computing in the background…"
    assert np.all(app.cloud.colors == 200)  # neutral grey until ready
    app.point_size.value = 0.07  # the GUI is not blocked
    assert app.cloud.point_size == pytest.approx(0.07)
    assert not app.wait_layers(0.2)
    release.set()
    assert app.wait_layers(30)
    assert app.layer_status.value.startswith("refined labels: ready")
    palette = load_schema("mangrove3d").palette()
    assert np.all(app.cloud.colors == palette[5]) and "computing" not in app.status.value


def test_region_wraps_around_the_azimuth_and_ray_picking() -> None:
    pixel = np.array([[1, 0], [1, 179], [1, 90], [-1, -1]], np.int32)
    assert region_points(pixel, bbox=(0, 170, 5, 10)).tolist() == [0, 1]
    pts = np.array([[10, 0, 0], [10, 1, 0], [-10, 0, 0]], np.float32)
    assert nearest_to_ray(pts, np.zeros(3), np.array([1.0, 0.08, 0]), 5.0) == 1
    assert nearest_to_ray(pts, np.zeros(3), np.array([0.0, 0.0, 1.0]), 5.0) is None
    # within the drawn size of the ray, the front-most point wins (it hides the others)
    row = np.array([[5, 0.01, 0], [3, 0.02, 0], [4, 0, 0]], np.float32)
    assert nearest_to_ray(row, np.zeros(3), np.array([1.0, 0, 0]), 1.0) == 2
    assert nearest_to_ray(row, np.zeros(3), np.array([1.0, 0, 0]), 1.0, radius=0.05) == 1


@pytest.mark.slow
def test_folder_source_layers_and_preselected_scan(server: Any, tmp_path: Path) -> None:
    data = make_projected(tmp_path, seeds=(0, 1))
    source = FolderSource(data)
    assert source.scans() == ["plot0", "plot1"]
    app = ViewerApp(source, server=server, scan="plot1", max_points=5000)
    assert app.scan_dd.value == "plot1" and app.view is not None and app.view.name == "plot1"
    layers = app.layer_dd.options
    assert {"ground truth", "current labels", "refined labels", "IRZ", "N3"} <= set(layers)
    assert app.layer_dd.value == "current labels"
    assert app.wait_layers(120)
    truth = app.view.labels("ground truth")
    current = app.view.labels("current labels")
    assert np.mean(current == truth) > 0.9
    app.scan_dd.value = "plot0"  # switching scans from the GUI
    assert app.view.name == "plot0" and len(app.cloud.points) == min(5000, len(app.view.xyz))
    app.layer_dd.value = "refined labels"
    assert app.wait_layers(300), app.layer_status.value
    assert app.layer_status.value.startswith("refined labels: ready")
    refined = app.view.labels("refined labels")
    palette = app.view.schema.palette()
    assert np.array_equal(app.cloud.colors, palette[refined[app.shown]])
