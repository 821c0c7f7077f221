"""Tiles with wrapping buffers and exact stitching."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from models.infer import member_logits
from models.tiling import TileParams, core_mask, cut_tiles, plan_tiles, stitch


def test_paper_grid_gives_five_tiles_of_544_by_352() -> None:
    layout = plan_tiles(540, 1440)
    assert layout.n_tiles == 5 and layout.core == 288
    assert (layout.tile_h, layout.tile_w) == (544, 352)
    tiles = cut_tiles(torch.zeros(3, 540, 1440), layout)
    assert tiles.shape == (5, 3, 544, 352)


@pytest.mark.parametrize(
    ("h", "w", "params"),
    [
        (540, 1440, TileParams()),
        (37, 101, TileParams(n_tiles=4, buffer=7, multiple=8)),
        (33, 50, TileParams(n_tiles=7, buffer=40, multiple=16)),  # buffer wider than a core
        (16, 64, TileParams(n_tiles=1, buffer=5)),
    ],
)
def test_stitching_inverts_cutting_exactly(h: int, w: int, params: TileParams) -> None:
    x = torch.randn(2, 3, h, w)
    layout = plan_tiles(h, w, params)
    tiles = cut_tiles(x, layout)
    assert tiles.shape[-2] % params.multiple == 0 and tiles.shape[-1] % params.multiple == 0
    assert torch.equal(stitch(tiles, layout), x)
    # every pixel belongs to exactly one tile core
    owner = torch.zeros(h, w)
    for i in range(layout.n_tiles):
        start, stop = layout.core_span(i)
        owner[:, start:stop] += 1
    assert torch.equal(owner, torch.ones(h, w))
    assert int(core_mask(layout).sum()) == h * w


def test_buffers_wrap_around_the_azimuth_seam() -> None:
    h, w = 8, 60
    x = torch.arange(w, dtype=torch.float32).expand(1, h, w).clone()
    layout = plan_tiles(h, w, TileParams(n_tiles=3, buffer=4, multiple=4))
    tiles = cut_tiles(x, layout)
    first, last = tiles[0, 0, 0], tiles[-1, 0, 0]
    assert first[:4].tolist() == [56, 57, 58, 59]  # left buffer of tile 0 = end of the scan
    assert first[4:6].tolist() == [0, 1]
    start, stop = layout.core_span(layout.n_tiles - 1)
    right = last[4 + stop - start :]
    assert right[:4].tolist() == [0, 1, 2, 3]  # right buffer of the last tile = scan start
    assert not torch.any(tiles[:, :, h:] != 0)  # padding rows are zeros


def test_tiled_identity_model_reproduces_its_input() -> None:
    image = np.random.default_rng(0).normal(size=(4, 45, 130)).astype(np.float32)
    params = TileParams(n_tiles=5, buffer=16, multiple=32)
    out = member_logits(nn.Identity(), image, params, device=torch.device("cpu"), batch_size=2)
    assert out.shape == image.shape
    assert np.array_equal(out.numpy(), image)
