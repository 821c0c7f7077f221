"""PNG rendering: sizes, colormaps, palettes, void pixels black, atomic round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spherelabel.errors import ConfigError
from spherelabel.render import (
    UncertaintyCmap,
    colormap_lut,
    map_indices,
    read_png,
    render_labels,
    render_map,
    render_rgb,
    render_stack,
    render_uncertainty,
    write_png,
)
from spherelabel.schemas import load_schema


@pytest.fixture
def ramp() -> tuple[np.ndarray, np.ndarray]:
    values = np.tile(np.linspace(0.01, 1.0, 16, dtype=np.float32), (8, 1))
    valid = np.ones(values.shape, dtype=bool)
    valid[:, :2] = False
    return values, valid


def test_single_map_uses_plasma_and_void_is_black(ramp: tuple[np.ndarray, np.ndarray]) -> None:
    values, valid = ramp
    rgb = render_map(values, valid)
    assert rgb.shape == (8, 16, 3) and rgb.dtype == np.uint8
    assert np.all(rgb[~valid] == 0)
    lut = colormap_lut("plasma")
    assert tuple(lut[0]) == (0, 0, 0) and tuple(lut[1]) == (13, 8, 135)  # plasma's dark blue end
    np.testing.assert_array_equal(rgb[0, 2], lut[1])  # lowest valid value
    np.testing.assert_array_equal(rgb[0, -1], lut[255])  # highest
    np.testing.assert_array_equal(map_indices(values, valid)[0, [0, 2, -1]], [0, 1, 255])


def test_constant_map_renders_without_nan(ramp: tuple[np.ndarray, np.ndarray]) -> None:
    _, valid = ramp
    rgb = render_map(np.full(valid.shape, 0.5, np.float32), valid)
    assert np.all(rgb[valid] == colormap_lut("plasma")[255])


def test_stack_rgb_channel_order_and_panels(ramp: tuple[np.ndarray, np.ndarray]) -> None:
    _, valid = ramp
    h, w = valid.shape
    red = np.stack([np.ones((h, w)), np.zeros((h, w)), np.zeros((h, w))]).astype(np.float32)
    rgb = render_rgb(red, valid)
    assert tuple(rgb[0, 5]) == (255, 0, 0) and tuple(rgb[0, 0]) == (0, 0, 0)
    nine = np.concatenate([red, red[[1, 0, 2]], red[[2, 1, 0]]])
    tall = render_stack(nine, valid)
    assert tall.shape == (3 * h, w, 3)
    assert tuple(tall[h, 5]) == (0, 255, 0) and tuple(tall[2 * h, 5]) == (0, 0, 255)
    with pytest.raises(ConfigError):
        render_stack(nine[:4], valid)


def test_raw_stack_normalises_each_channel(ramp: tuple[np.ndarray, np.ndarray]) -> None:
    values, valid = ramp
    raw = np.stack([values * 100, values * 5 + 3, -values]).astype(np.float32)
    rgb = render_rgb(raw, valid, normalise=True)
    assert rgb[0, 2, 0] == 0 and rgb[0, -1, 0] == 255
    assert rgb[0, 2, 2] == 255 and rgb[0, -1, 2] == 0


def test_labels_use_the_schema_palette_and_void_black() -> None:
    schema = load_schema("mangrove3d")
    palette = schema.palette()
    mask = np.array([[0, 1, 2], [3, 255, 1]], dtype=np.uint8)
    rgb = render_labels(mask, palette)
    assert rgb.shape == (2, 3, 3)
    assert tuple(rgb[0, 0]) == (0, 0, 0)
    assert tuple(rgb[0, 1]) == schema.classes[1].rgb
    assert tuple(rgb[1, 1]) == (128, 128, 128)  # unlabelled grey


@pytest.mark.parametrize("cmap", ["hot", "cividis"])
def test_uncertainty_colormaps_from_zero(
    cmap: UncertaintyCmap, ramp: tuple[np.ndarray, np.ndarray]
) -> None:
    values, valid = ramp
    rgb = render_uncertainty(values, valid, cmap=cmap, vmax=2.0)
    lut = colormap_lut(cmap)
    np.testing.assert_array_equal(rgb[0, -1], lut[128])  # 1.0 of 2.0 is mid-scale
    assert np.all(rgb[~valid] == 0)


def test_unknown_colormaps_are_config_errors(ramp: tuple[np.ndarray, np.ndarray]) -> None:
    values, valid = ramp
    with pytest.raises(ConfigError):
        render_map(values, valid, cmap="no_such_map")
    with pytest.raises(ConfigError):
        render_uncertainty(values, valid, cmap="jet")  # type: ignore[arg-type]


def test_png_round_trip_is_exact(tmp_path: Path, ramp: tuple[np.ndarray, np.ndarray]) -> None:
    values, valid = ramp
    rgb = render_map(values, valid)
    path = write_png(tmp_path / "sub" / "map.png", rgb)
    np.testing.assert_array_equal(read_png(path), rgb)
    ids = np.arange(48, dtype=np.uint8).reshape(6, 8)
    np.testing.assert_array_equal(read_png(write_png(tmp_path / "ids.png", ids)), ids)
    lut = colormap_lut("plasma")
    indexed = write_png(tmp_path / "indexed.png", map_indices(values, valid), palette=lut)
    np.testing.assert_array_equal(read_png(indexed), rgb)  # palette PNG = the same colours
    names = sorted(p.name for p in tmp_path.rglob("*"))
    assert names == ["ids.png", "indexed.png", "map.png", "sub"]  # no temporary file left
    with pytest.raises(ConfigError):
        write_png(tmp_path / "bad.png", values)
