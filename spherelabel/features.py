"""Per-point normals and covariance eigen-descriptors (paper Stage 1 and supplement S1).

For each point, the neighbourhood is the ``max_neighbors`` *nearest* points within ``radius``
(itself included; the paper's Mangrove3D setting 0.06 m / 50; its own code kept the first indices,
not the nearest), or, with ``adaptive``, within r_i = clamp(scale · d_(k), r_min, r_max) where d_(k)
is the distance to the k-th nearest other point (paper: λ = 1.5, k = 20, [0.02, 0.3] m). The
covariance is C = 1/(N−1) Σ (x_j − x̄)(x_j − x̄)ᵀ (paper), with eigenvalues λ1 ≤ λ2 ≤ λ3 and the
normal = eigenvector of λ1, oriented toward the scanner (the origin of the scanner frame).

Descriptors under their standard names (Weinmann et al.), from the eigenvalues:
linearity (λ3−λ2)/λ3, planarity (λ2−λ1)/λ3, sphericity λ1/λ3, anisotropy (λ3−λ1)/λ3,
omnivariance ∛(λ1λ2λ3), curvature (change of curvature) λ1/Σλ, verticality 1 − |n_z|.

The paper's C.A.P stack is ``cap()``: κ = λ1/Σλ, A = (λ3−λ2)/λ3, P = (λ2−λ1)/λ3, by its formulas.
Note that the paper calls A "anisotropy", but (λ3−λ2)/λ3 is the usual *linearity*; the standard
anisotropy is (λ3−λ1)/λ3.

Points with fewer than ``min_neighbors`` neighbours, or a degenerate neighbourhood (all points
equal), get NaN eigenvalues, normals and descriptors and ``valid`` False.

Large scans are cut into azimuth × elevation tiles padded with their neighbours (spherelabel.tiles),
so peak memory follows ``tile_points``; the result is the same as untiled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .covariance import feature_kernel
from .neighbours import GROUP_SIZE, build_index
from .progress import ProgressFn, no_progress, scaled
from .tiles import plan_tiles

DESCRIPTORS: tuple[str, ...] = (
    "linearity",
    "planarity",
    "sphericity",
    "anisotropy",
    "omnivariance",
    "curvature",
    "verticality",
)
ALIASES = {"change_of_curvature": "curvature", "surface_variation": "curvature"}


class FeatureParams(BaseModel):
    """Neighbourhood and tiling parameters (defaults: the paper's Mangrove3D setting)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    radius: float = Field(0.06, gt=0, description="fixed neighbourhood radius (m)")
    max_neighbors: int = Field(50, ge=3, le=1024, description="cap: keep the nearest this many")
    adaptive: bool = Field(False, description="adaptive radius clamp(scale·d_(k), r_min, r_max)")
    k: int = Field(20, ge=1, le=1023, description="adaptive: which neighbour's distance")
    scale: float = Field(1.5, gt=0, description="adaptive: λ")
    r_min: float = Field(0.02, gt=0, description="adaptive: smallest radius (m)")
    r_max: float = Field(0.3, gt=0, description="adaptive: largest radius (m)")
    min_neighbors: int = Field(3, ge=3, description="fewer neighbours (self included): NaN + flag")
    tile_points: int = Field(2_000_000, ge=1000, description="core points per tile at most")

    @model_validator(mode="after")
    def _check(self) -> FeatureParams:
        if self.r_max < self.r_min:
            raise ValueError("r_max must be >= r_min")
        if self.min_neighbors > self.max_neighbors:
            raise ValueError("min_neighbors must be <= max_neighbors")
        return self

    @property
    def search_radius(self) -> float:
        """The largest distance any neighbourhood can reach (the tiles' padding)."""
        return self.r_max if self.adaptive else self.radius


@dataclass
class PointFeatures:
    """Per-point covariance features.

    Attributes:
        normals: (N, 3) float32 unit normals oriented toward the scanner; NaN where invalid.
        eigenvalues: (N, 3) float32 ascending λ1 <= λ2 <= λ3 of the 1/(N−1) covariance; NaN where
            invalid.
        neighbor_count: (N,) int32 neighbours used, the point itself included.
        valid: (N,) bool, False where too few neighbours or a degenerate neighbourhood.
        radius: (N,) float32 radius used (the adaptive r_i, or the fixed radius).
    """

    normals: np.ndarray
    eigenvalues: np.ndarray
    neighbor_count: np.ndarray
    valid: np.ndarray
    radius: np.ndarray

    def __len__(self) -> int:
        return len(self.valid)

    def descriptor(self, name: str) -> np.ndarray:
        """(N,) float32 descriptor by standard name (see DESCRIPTORS); NaN where invalid."""
        name = ALIASES.get(name, name)
        l1, l2, l3 = (self.eigenvalues[:, i].astype(np.float64) for i in range(3))
        with np.errstate(invalid="ignore", divide="ignore"):
            if name == "linearity":
                out = (l3 - l2) / l3
            elif name == "planarity":
                out = (l2 - l1) / l3
            elif name == "sphericity":
                out = l1 / l3
            elif name == "anisotropy":
                out = (l3 - l1) / l3
            elif name == "omnivariance":
                out = np.cbrt(l1 * l2 * l3)
            elif name == "curvature":
                out = l1 / (l1 + l2 + l3)
            elif name == "verticality":
                out = 1.0 - np.abs(self.normals[:, 2].astype(np.float64))
            else:
                raise KeyError(f"unknown descriptor {name!r}; known: {', '.join(DESCRIPTORS)}")
        return out.astype(np.float32)

    def descriptors(self) -> dict[str, np.ndarray]:
        """Every descriptor of DESCRIPTORS by name."""
        return {name: self.descriptor(name) for name in DESCRIPTORS}

    def cap(self) -> np.ndarray:
        """(N, 3) float32 the paper's C.A.P: κ = λ1/Σλ, A = (λ3−λ2)/λ3, P = (λ2−λ1)/λ3.

        The paper calls A "anisotropy"; it is the usual linearity (see the module docstring).
        """
        return np.stack(
            [
                self.descriptor("curvature"),
                self.descriptor("linearity"),
                self.descriptor("planarity"),
            ],
            axis=1,
        )


def compute_features(
    xyz: np.ndarray,
    params: FeatureParams | None = None,
    *,
    progress: ProgressFn = no_progress,
) -> PointFeatures:
    """Normals and eigenvalues of (N, 3) float32 scanner-frame points (see the module docstring)."""
    params = params or FeatureParams()
    pts = np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1, 3)
    n = len(pts)
    eig = np.full((n, 3), np.nan, dtype=np.float32)
    nrm = np.full((n, 3), np.nan, dtype=np.float32)
    cnt = np.zeros(n, dtype=np.int32)
    rad = np.zeros(n, dtype=np.float32)
    finite = np.isfinite(pts).all(axis=1)
    usable = np.flatnonzero(finite)
    if len(usable):
        progress(0.0, "planning tiles")
        tiles = plan_tiles(pts[usable], max_points=params.tile_points, margin=params.search_radius)
        total = sum(len(t.core) for t in tiles)
        done = 0
        for number, tile in enumerate(tiles):
            span = (done / total, (done + len(tile.core)) / total)
            step = scaled(progress, *span)
            ids = usable[np.concatenate([tile.core, tile.halo])]
            _tile_features(pts[ids], len(tile.core), params, ids, eig, nrm, cnt, rad, step)
            done += len(tile.core)
            progress(done / total, f"tile {number + 1}/{len(tiles)}")
    progress(1.0, "features done")
    valid = np.isfinite(eig[:, 2])
    return PointFeatures(normals=nrm, eigenvalues=eig, neighbor_count=cnt, valid=valid, radius=rad)


def _tile_features(
    tile_xyz: np.ndarray,
    n_core: int,
    params: FeatureParams,
    ids: np.ndarray,
    eig: np.ndarray,
    nrm: np.ndarray,
    cnt: np.ndarray,
    rad: np.ndarray,
    progress: ProgressFn,
) -> None:
    """Features of the first ``n_core`` points of a tile, written to rows ``ids[:n_core]``."""
    index = build_index(tile_xyz)
    m = index.size
    key = ids[index.order]  # scan-wide index: ties break the same way whatever the tiling
    query = index.order < n_core
    groups = np.unique(np.flatnonzero(query) // GROUP_SIZE)
    heap_k = max(params.max_neighbors, params.k + 1) if params.adaptive else params.max_neighbors
    out_eig = np.empty((m, 3), dtype=np.float32)
    out_nrm = np.empty((m, 3), dtype=np.float32)
    out_cnt = np.zeros(m, dtype=np.int32)
    out_rad = np.zeros(m, dtype=np.float32)
    # >= 2048 groups (~131 k points) per call: each parallel launch costs milliseconds when
    # the machine is loaded, which small scans felt; more calls only refine the progress
    chunks = np.array_split(groups, max(1, min(16, len(groups) // 2048)))
    threads = nb.get_num_threads()
    # chunk size 1: work units are handed out one at a time, so a thread paused by the OS (these
    # machines are shared) does not hold the others up
    previous = nb.set_parallel_chunksize(1)
    try:
        for i, chunk in enumerate(chunks):
            feature_kernel(
                index.points, key, index.lo, index.hi, index.n_leaves, query, chunk,
                heap_k, params.max_neighbors, params.search_radius**2, params.adaptive, params.k,
                params.scale, params.r_min, params.r_max, params.min_neighbors,
                out_eig, out_nrm, out_cnt, out_rad, max(1, min(len(chunk), 16 * threads)),
            )  # fmt: skip
            progress((i + 1) / len(chunks), "normals and eigenvalues")
    finally:
        nb.set_parallel_chunksize(previous)
    rows = ids[index.order[query]]
    eig[rows] = out_eig[query]
    nrm[rows] = out_nrm[query]
    cnt[rows] = out_cnt[query]
    rad[rows] = out_rad[query]
