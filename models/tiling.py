"""Vertical tiles with azimuth-wrapping buffers, and their exact stitching (paper, Stage 2).

A scan image (C, H, W) is cut into ``n`` vertical tiles. Tile ``i`` owns the core columns
``[i·core, min((i+1)·core, W))`` and sees ``buffer`` extra columns on each side; columns are taken
modulo W, so the buffers of the first and last tiles wrap around the 0/360° seam instead of being
zero-padded. Tile width and height are rounded up to a multiple of ``multiple`` (the encoders'
output stride): extra width becomes extra right buffer, extra height is zero rows at the bottom.
For 540 × 1440 with the defaults: 5 tiles of 544 × 352 (288 core columns + 2 × 32).

Loss and metrics only see tile cores (``core_mask``), and ``stitch`` copies each core back, so
every pixel of the scan comes from exactly one tile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from pydantic import BaseModel, ConfigDict, Field


class TileParams(BaseModel):
    """How to tile a scan image."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    n_tiles: int = Field(default=5, ge=1, description="vertical tiles per scan")
    buffer: int = Field(default=32, ge=0, description="context columns on each side of a core")
    multiple: int = Field(
        default=32, ge=1, description="tile height and width are multiples of this"
    )


@dataclass(frozen=True)
class TileLayout:
    """Tiles of one (H, W) grid.

    Attributes:
        height, width: the scan grid (H, W).
        core: core columns per tile (the last tile's core may be narrower).
        tile_h, tile_w: tile size, multiples of ``params.multiple``.
        columns: (n, tile_w) int64 scan column of every tile column (modulo W).
        params: the TileParams it was planned with.
    """

    height: int
    width: int
    core: int
    tile_h: int
    tile_w: int
    columns: torch.Tensor
    params: TileParams

    @property
    def n_tiles(self) -> int:
        return int(self.columns.shape[0])

    def core_span(self, i: int) -> tuple[int, int]:
        """Scan columns [start, stop) owned by tile ``i``."""
        start = i * self.core
        return start, min(start + self.core, self.width)


def plan_tiles(height: int, width: int, params: TileParams | None = None) -> TileLayout:
    """The tile layout for an (H, W) grid; any H, W >= 1 works."""
    params = params or TileParams()
    n = min(params.n_tiles, width)
    core = math.ceil(width / n)
    n = math.ceil(width / core)  # fewer tiles when rounding the core up leaves the last one empty
    m = params.multiple
    tile_w = math.ceil((core + 2 * params.buffer) / m) * m
    tile_h = math.ceil(height / m) * m
    starts = torch.arange(n, dtype=torch.int64)[:, None] * core - params.buffer
    columns = (starts + torch.arange(tile_w, dtype=torch.int64)[None, :]) % width
    return TileLayout(height, width, core, tile_h, tile_w, columns, params)


def cut_tiles(image: torch.Tensor, layout: TileLayout) -> torch.Tensor:
    """(C, H, W) or (B, C, H, W) -> (n·B, C, tile_h, tile_w) tiles, tile-major; zeros below H."""
    batched = image if image.ndim == 4 else image[None]
    b, c, h, w = batched.shape
    if (h, w) != (layout.height, layout.width):
        raise ValueError(f"image is {h}×{w}, layout is for {layout.height}×{layout.width}")
    cols = layout.columns.to(batched.device).reshape(-1)
    tiles = batched.index_select(3, cols).reshape(b, c, h, layout.n_tiles, layout.tile_w)
    tiles = tiles.permute(3, 0, 1, 2, 4).reshape(layout.n_tiles * b, c, h, layout.tile_w)
    if layout.tile_h > h:
        tiles = torch.nn.functional.pad(tiles, (0, 0, 0, layout.tile_h - h))
    return tiles.contiguous()


def core_mask(layout: TileLayout, device: torch.device | str = "cpu") -> torch.Tensor:
    """(n, tile_h, tile_w) bool: True on the pixels each tile owns (scan rows, core columns)."""
    mask = torch.zeros(layout.n_tiles, layout.tile_h, layout.tile_w, dtype=torch.bool)
    b = layout.params.buffer
    for i in range(layout.n_tiles):
        start, stop = layout.core_span(i)
        mask[i, : layout.height, b : b + stop - start] = True
    return mask.to(device)


def stitch(tiles: torch.Tensor, layout: TileLayout) -> torch.Tensor:
    """(n·B, K, tile_h, tile_w) tiles (tile-major, as ``cut_tiles``) -> (B, K, H, W) from cores."""
    n, b = layout.n_tiles, tiles.shape[0] // layout.n_tiles
    k = tiles.shape[1]
    tiles = tiles.reshape(n, b, k, layout.tile_h, layout.tile_w)
    out = tiles.new_empty(b, k, layout.height, layout.width)
    buf = layout.params.buffer
    for i in range(n):
        start, stop = layout.core_span(i)
        out[..., start:stop] = tiles[i, :, :, : layout.height, buf : buf + stop - start]
    return out
