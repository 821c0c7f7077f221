"""3D label refinement (paper, Stage 3 and supplement S3): kNN vote, then Random-Forest relabelling.

1. kNN majority vote (Eqs. knn, knn_vote): each labelled point looks at its ``knn_k`` nearest other
   labelled points; when the majority class holds a share ≥ ``vote_threshold`` of their votes the
   point takes it (the authors' code: k = 50, 0.8). Unlabelled points (255) neither vote nor change.
2. Random Forest (Eqs. rf_core, rf_update): the *reliable core* is the points whose back-projected
   label equals their neighbours' majority (with a share ≥ ``core_min_share``) and is not Void.
   A class-balanced forest is trained on a bounded, class-balanced sample of the core on multiscale
   per-point features and applied to the *suspect* points (labelled, not core): where its top
   probability is ≥ ``rf_confidence`` (0.85 in the authors' code; the paper's text says 0.8) its
   class wins, otherwise the kNN label.

The features: xyz, range, intensity, and the eigen-descriptors at two scales. The fine scale is
Stage 1's own per-point features (``features.compute_features``, what the projected folder keeps in
point_features.npy), reused rather than recomputed; the coarse scale (``coarse_radius_m``) is
computed on a voxel-subsampled cloud (one centroid per ``coarse_voxel_m`` voxel, ~10× fewer
points) and gathered back to the points of each voxel, so it costs a fraction of a second scale
on the full cloud.

Then the refined labels are re-projected to a 2D mask (each pixel: its winner's label) with a diff
mask against the mask before refinement, and class histograms before/after (paper Fig. S3 d).
Everything is vectorised over points (kd-tree queries in chunks; the vote counts in a numba kernel,
spherelabel.vote).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .backproject import BackProjection, BackprojectParams, back_project, neighbour_vote
from .errors import LabelError
from .progress import ProgressFn, no_progress, scaled
from .projection import Projection
from .scan import UNLABELLED

if TYPE_CHECKING:
    from .features import PointFeatures


class RefineParams(BaseModel):
    """kNN vote and Random-Forest parameters (copied next to every refined artefact)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    knn_k: int = Field(default=50, ge=1, le=256, description="neighbours in the majority vote")
    vote_threshold: float = Field(
        default=0.8, gt=0, le=1, description="relabel when majority share ≥ this"
    )
    core_min_share: float = Field(
        default=0.5, ge=0, le=1, description="majority share a core point needs"
    )
    rf: bool = Field(default=True, description="run the Random-Forest relabelling")
    rf_confidence: float = Field(
        default=0.85, gt=0, le=1, description="forest overrides above this"
    )
    rf_trees: int = Field(default=24, ge=1, le=1000)
    rf_max_depth: int | None = Field(default=14, ge=1)
    rf_min_samples_leaf: int = Field(default=5, ge=1)
    rf_max_samples: float | None = Field(
        default=0.5, gt=0, le=1, description="bootstrap share per tree"
    )
    rf_max_per_class: int = Field(
        default=20_000, ge=10, description="core points per class in training"
    )
    rf_n_jobs: int = Field(default=2, ge=1, le=64, description="forest worker threads")
    coarse_radius_m: float | None = Field(
        default=0.3, gt=0, description="coarse descriptor scale (m); None: Stage 1's scale only"
    )
    coarse_voxel_m: float = Field(
        default=0.1, gt=0, description="voxel side of the cloud the coarse scale is computed on"
    )
    void_id: int | None = Field(default=0, ge=0, le=254, description="Void class id (never core)")
    seed: int = 0


@dataclass
class Refinement:
    """Per-point labels at each step of the refinement.

    Attributes:
        before: (N,) uint8 input labels (255 = unlabelled).
        knn: (N,) uint8 after the kNN vote.
        labels: (N,) uint8 final labels (after the forest when it ran).
        share: (N,) float32 majority share among the point's neighbours (0: no vote).
        core: (N,) bool reliable core (trained on).
        suspect: (N,) bool labelled points outside the core (the forest may relabel them).
        rf_override: (N,) bool points whose label the forest set.
        feature_names: the forest's feature columns ([] when it did not run).
        timings: seconds per phase (knn, features, rf_train, rf_predict).
        notes: what was skipped and why.
    """

    before: np.ndarray
    knn: np.ndarray
    labels: np.ndarray
    share: np.ndarray
    core: np.ndarray
    suspect: np.ndarray
    rf_override: np.ndarray
    feature_names: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def changed(self) -> dict[str, int]:
        return {
            "knn_changed": int(np.count_nonzero(self.knn != self.before)),
            "rf_changed": int(np.count_nonzero(self.labels != self.knn)),
            "total_changed": int(np.count_nonzero(self.labels != self.before)),
            "core": int(np.count_nonzero(self.core)),
            "suspect": int(np.count_nonzero(self.suspect)),
        }


def knn_vote(
    xyz: np.ndarray, labels: np.ndarray, params: RefineParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Majority vote of each point's ``knn_k`` nearest other labelled points.

    Args:
        xyz: (N, 3) float32 points.
        labels: (N,) uint8 labels; 255 = unlabelled (does not vote, is not relabelled).

    Returns:
        voted (N,) uint8 labels after the vote, majority (N,) uint8 the majority class
        (255: no vote), share (N,) float32 its share of the votes.
    """
    labelled = np.flatnonzero(labels != UNLABELLED)
    n = len(labels)
    query_donor = np.arange(len(labelled), dtype=np.int64)
    if len(labelled) == n:  # every point votes: no gathers, no scatters
        points = np.asarray(xyz)
        majority, share, _ = neighbour_vote(
            points, labels, points, k=params.knn_k, query_donor=query_donor
        )
    else:
        majority = np.full(n, UNLABELLED, dtype=np.uint8)
        share = np.zeros(n, dtype=np.float32)
        points = xyz[labelled]
        majority[labelled], share[labelled], _ = neighbour_vote(
            points, labels[labelled], points, k=params.knn_k, query_donor=query_donor
        )
    voted = labels.copy()
    flip = (majority != UNLABELLED) & (share >= params.vote_threshold)
    voted[flip] = majority[flip]
    return voted, majority, share


def voxel_centroids(xyz: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Centroids of the occupied ``voxel_m`` voxels of (N, 3) float32 ``xyz``.

    Returns (V, 3) float32 centroids and (N,) int64 the voxel of each point (-1: non-finite point).
    """
    finite = np.isfinite(xyz).all(axis=1)
    voxel = np.full(len(xyz), -1, dtype=np.int64)
    pts = xyz[finite].astype(np.float64)
    if not len(pts):
        return np.zeros((0, 3), dtype=np.float32), voxel
    cells = np.floor((pts - pts.min(axis=0)) / voxel_m).astype(np.int64)
    span = cells.max(axis=0) + 1
    key = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    _, inverse = np.unique(key, return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse).astype(np.float64)
    centroids = np.stack(
        [np.bincount(inverse, weights=pts[:, a]) / counts for a in range(3)], axis=1
    )
    voxel[finite] = inverse
    return centroids.astype(np.float32), voxel


def coarse_descriptors(
    xyz: np.ndarray, radius_m: float, voxel_m: float, *, progress: ProgressFn = no_progress
) -> dict[str, np.ndarray]:
    """Eigen-descriptors at ``radius_m`` of the voxel centroids, gathered back to every point.

    Args:
        xyz: (N, 3) float32 scanner-frame points.

    Returns:
        name -> (N,) float32 descriptor of the point's voxel (NaN: invalid or non-finite point).
    """
    from .features import FeatureParams, compute_features

    centroids, voxel = voxel_centroids(xyz, voxel_m)
    feats = compute_features(centroids, FeatureParams(radius=radius_m), progress=progress)
    out = {}
    for name, values in feats.descriptors().items():
        gathered = np.append(values, np.float32(np.nan))[voxel]  # voxel -1 -> the NaN
        out[name] = gathered.astype(np.float32)
    return out


def point_features(
    xyz: np.ndarray,
    intensity: np.ndarray | None,
    fine: PointFeatures,
    *,
    coarse_radius_m: float | None = 0.3,
    coarse_voxel_m: float = 0.1,
    progress: ProgressFn = no_progress,
) -> tuple[np.ndarray, list[str]]:
    """Multiscale per-point features for the forest: (N, F) float32 and the F column names.

    xyz and range (scanner frame), normals and eigen-descriptors of Stage 1's ``fine`` features,
    the coarse descriptors (``coarse_descriptors``) unless ``coarse_radius_m`` is None, intensity
    when the scan has one. Invalid features (too few neighbours) are -1, a value no descriptor
    takes, so the forest can split on "no neighbourhood".

    Args:
        xyz: (N, 3) float32 scanner-frame points.
        intensity: (N,) float or None.
        fine: Stage 1's per-point features of ``xyz`` (``features.compute_features``).
    """
    if len(fine) != len(xyz):
        raise LabelError(f"{len(fine)} per-point features for {len(xyz)} points")
    columns = [xyz[:, 0], xyz[:, 1], xyz[:, 2], np.linalg.norm(xyz, axis=1)]
    names = ["x", "y", "z", "range", "nx", "ny", "nz"]
    columns += [fine.normals[:, 0], fine.normals[:, 1], fine.normals[:, 2]]
    for name, values in fine.descriptors().items():
        columns.append(values)
        names.append(name)
    if coarse_radius_m is not None:
        coarse = coarse_descriptors(xyz, coarse_radius_m, coarse_voxel_m, progress=progress)
        for name, values in coarse.items():
            columns.append(values)
            names.append(f"{name}@{coarse_radius_m:g}")
    if intensity is not None:
        columns.append(np.asarray(intensity, dtype=np.float32))
        names.append("intensity")
    table = np.stack([np.asarray(c, dtype=np.float32) for c in columns], axis=1)
    return np.nan_to_num(table, nan=-1.0, posinf=-1.0, neginf=-1.0), names


def balanced_sample(labels: np.ndarray, per_class: int, seed: int) -> np.ndarray:
    """Sorted indices of at most ``per_class`` random entries of each class in (M,) ``labels``."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(labels))
    shuffled = labels[order]
    # rank of each entry within its class in the shuffled order, vectorised via a stable sort
    by_class = np.argsort(shuffled, kind="stable")
    sorted_labels = shuffled[by_class]
    first = np.searchsorted(sorted_labels, sorted_labels, side="left")
    keep = by_class[(np.arange(len(by_class)) - first) < per_class]
    return np.sort(order[keep])


def rf_relabel(
    features: np.ndarray,
    labels: np.ndarray,
    core: np.ndarray,
    suspect: np.ndarray,
    fallback: np.ndarray,
    params: RefineParams,
    timings: dict[str, float],
    notes: list[str],
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. rf_update: train on the core, relabel confident suspects; others keep ``fallback``.

    Returns the final (N,) uint8 labels and the (N,) bool mask of points the forest set.
    """
    from sklearn.ensemble import RandomForestClassifier

    out = fallback.copy()
    override = np.zeros(len(labels), dtype=bool)
    core_idx = np.flatnonzero(core)
    classes = np.unique(labels[core_idx])
    if len(classes) < 2 or not suspect.any():
        notes.append(f"forest skipped: {len(classes)} core classes, {int(suspect.sum())} suspects")
        return out, override
    train = core_idx[balanced_sample(labels[core_idx], params.rf_max_per_class, params.seed)]
    forest = RandomForestClassifier(
        n_estimators=params.rf_trees,
        max_depth=params.rf_max_depth,
        min_samples_leaf=params.rf_min_samples_leaf,
        max_samples=params.rf_max_samples,
        class_weight="balanced",
        n_jobs=params.rf_n_jobs,
        random_state=params.seed,
    )
    t0 = time.perf_counter()
    forest.fit(features[train], labels[train])
    timings["rf_train"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sus = np.flatnonzero(suspect)
    for start in range(0, len(sus), 262_144):
        part = sus[start : start + 262_144]
        proba = forest.predict_proba(features[part])
        best = proba.argmax(axis=1)
        sure = proba[np.arange(len(part)), best] >= params.rf_confidence
        out[part[sure]] = forest.classes_[best[sure]].astype(np.uint8)
        override[part[sure]] = True
    timings["rf_predict"] = time.perf_counter() - t0
    return out, override


def refine(
    xyz: np.ndarray,
    labels: np.ndarray,
    params: RefineParams | None = None,
    *,
    intensity: np.ndarray | None = None,
    stage1: PointFeatures | None = None,
    features: tuple[np.ndarray, list[str]] | None = None,
    progress: ProgressFn = no_progress,
) -> Refinement:
    """kNN vote then Random-Forest relabelling of per-point labels.

    Args:
        xyz: (N, 3) float32 scanner-frame points.
        labels: (N,) uint8 back-projected labels; 255 = unlabelled.
        params: RefineParams() by default.
        intensity: (N,) intensity for the forest's features (None: not used).
        stage1: Stage 1's per-point features of ``xyz`` (the fine scale); when None and the
            forest runs they are computed here with ``FeatureParams()`` (noted: slow).
        features: a precomputed ``point_features`` table (wins over ``stage1``).
    """
    params = params or RefineParams()
    xyz = np.ascontiguousarray(xyz, dtype=np.float32)
    labels = np.asarray(labels)
    if labels.shape != (len(xyz),):
        raise LabelError(f"{labels.shape[0]} labels for {len(xyz)} points")
    labels = labels.astype(np.uint8)
    timings: dict[str, float] = {}
    notes: list[str] = []
    progress(0.0, "refine: kNN vote")
    t0 = time.perf_counter()
    voted, majority, share = knn_vote(xyz, labels, params)
    timings["knn"] = time.perf_counter() - t0
    labelled = labels != UNLABELLED
    not_void = labels != params.void_id if params.void_id is not None else True
    core = labelled & not_void & (labels == majority) & (share >= params.core_min_share)
    suspect = labelled & ~core
    final, override = voted, np.zeros(len(xyz), dtype=bool)
    names: list[str] = []
    if params.rf:
        progress(0.3, "refine: features")
        if features is None:
            if stage1 is None:
                from .features import FeatureParams, compute_features

                t0 = time.perf_counter()
                stage1 = compute_features(xyz, FeatureParams(), progress=scaled(progress, 0.3, 0.6))
                timings["stage1_features"] = time.perf_counter() - t0
                notes.append("Stage 1 features were not given: recomputed (FeatureParams())")
            t0 = time.perf_counter()
            features = point_features(
                xyz,
                intensity,
                stage1,
                coarse_radius_m=params.coarse_radius_m,
                coarse_voxel_m=params.coarse_voxel_m,
                progress=scaled(progress, 0.6, 0.7),
            )
            timings["features"] = time.perf_counter() - t0
        table, names = features
        progress(0.7, "refine: random forest")
        final, override = rf_relabel(table, labels, core, suspect, voted, params, timings, notes)
    progress(1.0, "refine: done")
    return Refinement(labels, voted, final, share, core, suspect, override, names, timings, notes)


def reproject(labels: np.ndarray, proj: Projection) -> np.ndarray:
    """(H, W) uint8 mask of per-point ``labels`` (N,): each pixel its winner's; 0 where empty."""
    mask = np.zeros(proj.shape, dtype=np.uint8)
    has = proj.winner >= 0
    mask[has] = labels[proj.winner[has]]
    return mask


def diff_mask(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels whose label changed between two (H, W) masks."""
    return np.asarray(before) != np.asarray(after)


def class_histogram(labels: np.ndarray, names: list[str]) -> dict[str, int]:
    """Points per class name (``names[id]``) plus ``unlabelled`` for 255."""
    counts = np.bincount(np.asarray(labels, dtype=np.int64), minlength=256)
    hist = {name: int(counts[i]) for i, name in enumerate(names)}
    hist["unlabelled"] = int(counts[UNLABELLED])
    return hist


@dataclass
class Stage3:
    """Back-projection + refinement of one scan, with the 2D products."""

    backprojection: BackProjection
    refinement: Refinement
    refined_mask: np.ndarray
    """(H, W) uint8 winner's refined label (0 Void where no point)."""
    diff: np.ndarray
    """(H, W) bool pixels whose label refinement changed (against the input mask's winners)."""
    outside: int
    """points outside the grid."""

    @property
    def labels(self) -> np.ndarray:
        return self.refinement.labels


def stage3(
    mask: np.ndarray,
    proj: Projection,
    xyz: np.ndarray,
    *,
    intensity: np.ndarray | None = None,
    stage1: PointFeatures | None = None,
    backproject_params: BackprojectParams | None = None,
    refine_params: RefineParams | None = None,
    progress: ProgressFn = no_progress,
) -> Stage3:
    """The whole of Stage 3 for one scan: occlusion-aware back-projection, kNN, RF, reprojection.

    Args:
        mask: (H, W) uint8 label mask on ``proj``'s grid (255 = unlabelled).
        proj: projection of ``xyz``.
        xyz: (N, 3) float32 scanner-frame points.
        intensity: (N,) or None, a forest feature.
        stage1: Stage 1's per-point features of ``xyz`` (else recomputed; see ``refine``).
    """
    progress(0.0, "back-projection")
    t0 = time.perf_counter()
    bp = back_project(mask, proj, xyz, backproject_params)
    bp_s = time.perf_counter() - t0
    ref = refine(
        xyz,
        bp.labels,
        refine_params,
        intensity=intensity,
        stage1=stage1,
        progress=scaled(progress, 0.1, 0.95),
    )
    ref.timings = {"backprojection": bp_s, **ref.timings}
    before = reproject(bp.labels, proj)
    refined = reproject(ref.labels, proj)
    progress(1.0, "stage 3 done")
    return Stage3(bp, ref, refined, diff_mask(before, refined), proj.outside_count)
