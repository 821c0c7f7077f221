"""PNG rendering of maps, stacks, label masks and uncertainty; void pixels are always black.

Every ``render_*`` function returns an (H, W, 3) uint8 image; ``write_png`` stores it atomically.
A colormap is a 256-entry palette: entry 0 is black (void), entries 1–255 sample the matplotlib
colormap from its low to its high end. Single maps are also available as palette indices
(``map_indices``), which ``write_png`` stores as an 8-bit palette PNG: 3× fewer bytes to compress.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np

from .errors import ConfigError
from .io.atomic import atomic_output

UncertaintyCmap = Literal["hot", "cividis"]
"""``hot`` as in the paper's figures; ``cividis`` is the colour-blind-safe alternative."""


@lru_cache(maxsize=8)
def colormap_lut(name: str) -> np.ndarray:
    """(256, 3) uint8 palette: 0 = black (void), 1..255 = matplotlib colormap ``name`` low..high."""
    from matplotlib import colormaps

    if name not in colormaps:
        raise ConfigError(f"unknown colormap {name!r}", hint="e.g. plasma, viridis, hot, cividis")
    lut = np.zeros((256, 3), dtype=np.uint8)
    lut[1:] = np.round(colormaps[name](np.linspace(0.0, 1.0, 255))[:, :3] * 255)
    return lut


def _unit(
    values: np.ndarray, valid: np.ndarray, vmin: float | None, vmax: float | None
) -> np.ndarray:
    """(H, W) float32 ``values`` scaled to [0, 1] between vmin and vmax (default: min/max over
    valid pixels); 0 on invalid or non-finite pixels."""
    good = valid & np.isfinite(values)
    out = np.zeros(values.shape, dtype=np.float32)
    v = values[good].astype(np.float32)
    if v.size == 0:
        return out
    lo = float(v.min()) if vmin is None else vmin
    hi = float(v.max()) if vmax is None else vmax
    out[good] = np.clip((v - lo) / (hi - lo), 0.0, 1.0) if hi > lo else 1.0
    return out


def _bytes(unit: np.ndarray) -> np.ndarray:
    """[0, 1] float -> 0..255 uint8 (rounded)."""
    return (unit * np.float32(255) + np.float32(0.5)).astype(np.uint8)


def map_indices(
    values: np.ndarray, valid: np.ndarray, *, vmin: float | None = None, vmax: float | None = None
) -> np.ndarray:
    """(H, W) uint8 palette indices of a map: 1..255 from vmin to vmax, 0 where not ``valid``."""
    unit = _unit(values, valid, vmin, vmax)
    index = (unit * np.float32(254) + np.float32(1.5)).astype(np.uint8)
    index[~valid] = 0
    return index


def render_map(
    values: np.ndarray,
    valid: np.ndarray,
    *,
    cmap: str = "plasma",
    vmin: float | None = None,
    vmax: float | None = None,
) -> np.ndarray:
    """One (H, W) map through a colormap (default: min..max of the valid pixels); void black."""
    return colormap_lut(cmap)[map_indices(values, valid, vmin=vmin, vmax=vmax)]


def render_rgb(channels: np.ndarray, valid: np.ndarray, *, normalise: bool = False) -> np.ndarray:
    """A (3, H, W) stack as RGB (channel 0 -> red).

    Values are taken as [0, 1] (the cube's preprocessed channels); ``normalise`` stretches each
    channel min-max over the valid pixels instead (raw stacks in physical units).
    """
    if channels.shape[0] != 3:
        raise ConfigError(f"an RGB rendering needs 3 channels, got {channels.shape[0]}")
    if normalise:
        planes = [_unit(c, valid, None, None) for c in channels]
    else:
        planes = [_unit(c, valid, 0.0, 1.0) for c in channels]
    return np.stack([_bytes(p) for p in planes], axis=-1)


def render_stack(channels: np.ndarray, valid: np.ndarray, *, normalise: bool = False) -> np.ndarray:
    """A (3k, H, W) stack: its k RGB groups one under another -> (k·H, W, 3)."""
    if channels.shape[0] % 3:
        raise ConfigError(f"a stack has groups of 3 channels, got {channels.shape[0]}")
    panels = [
        render_rgb(channels[i : i + 3], valid, normalise=normalise)
        for i in range(0, len(channels), 3)
    ]
    return np.concatenate(panels, axis=0)


def render_labels(mask: np.ndarray, palette: np.ndarray, *, void: int | None = 0) -> np.ndarray:
    """(H, W) uint8 class ids through a (256, 3) uint8 palette; id ``void`` -> black."""
    rgb = palette[mask]
    if void is not None:
        rgb[mask == void] = 0
    return rgb


def render_uncertainty(
    values: np.ndarray,
    valid: np.ndarray,
    *,
    cmap: UncertaintyCmap = "hot",
    vmax: float | None = None,
) -> np.ndarray:
    """An (H, W) uncertainty map (entropy, mutual information) from 0 to ``vmax`` (default max)."""
    if cmap not in ("hot", "cividis"):
        raise ConfigError(f"unknown uncertainty colormap {cmap!r}", hint="hot or cividis")
    return render_map(values, valid, cmap=cmap, vmin=0.0, vmax=vmax)


def encode_png(image: np.ndarray, *, palette: np.ndarray | None = None) -> bytes:
    """An (H, W, 3) or (H, W) uint8 image as PNG bytes, fast rather than small.

    With a (256, 3) uint8 ``palette`` an (H, W) image is stored as palette indices (8-bit
    colour PNG); without, an (H, W) image is greyscale (e.g. a mask of class ids).
    """
    import io

    from PIL import Image

    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ConfigError(f"a PNG needs (H, W[, 3]) uint8, got {image.shape} {image.dtype}")
    img = Image.fromarray(np.ascontiguousarray(image))
    if palette is not None:
        if image.ndim != 2:
            raise ConfigError("a palette PNG needs an (H, W) index image")
        img = img.convert("P")
        img.putpalette(np.asarray(palette, dtype=np.uint8).reshape(-1).tolist())
    buf = io.BytesIO()
    img.save(buf, format="PNG", compress_level=1)  # previews: speed over size
    return buf.getvalue()


def write_png(path: str | Path, image: np.ndarray, *, palette: np.ndarray | None = None) -> Path:
    """Write ``encode_png(image, palette=palette)`` to ``path`` atomically (temp file + rename)."""
    data = encode_png(image, palette=palette)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as fh:
        fh.write(data)
    return path


def read_png(path: str | Path) -> np.ndarray:
    """An (H, W, 3) (colour or palette PNG) or (H, W) (greyscale) uint8 array from a PNG."""
    from PIL import Image

    with Image.open(path) as img:
        if img.mode == "P":
            return np.asarray(img.convert("RGB")).copy()
        return np.asarray(img).copy()
