"""Where the scanner stood: a given position, the file's pose, or an estimate from the points.

A single-position TLS scan is the set of first hits of beams cast on a regular angular pattern
(equal zenith and azimuth steps) from one centre. Seen from that centre, and only from there,

1. the points are spread evenly over the (zenith, azimuth) cells the scan covers: the count of
   points per 1° cell is as even as a random sample of them can be (Poisson). Seen from anywhere
   else the near points spread out and the far ones bunch up; and
2. no point hides behind another: each beam stopped at its first hit, so no point lies behind
   a clearly nearer one in the same direction. Seen from below the ground, or from beside a trunk,
   the nearer surface covers points that the scanner saw.

``estimate_scanner_position`` measures both on a random sample of the points (49,152 at most;
the coordinates are float32 relative to the sample's mean, so a UTM offset costs nothing) and
minimises ``score = dispersion + HIDDEN_WEIGHT * hidden``:

- dispersion: the excess of ``cells * sum(n_c**2) / N**2`` over its Poisson value ``cells / N``
  (``n_c`` points in each of the ``cells`` occupied cells, ``N`` points): about 0 for an even
  spread, large when points bunch up;
- hidden: the share of points farther than ``(1 + HIDDEN_TOLERANCE)`` times the nearest point of
  their cell (multi-return scans have a few per cent; a merged plot seen from one of its
  scanners has far more).

The search starts from seeds above the lowest points under the middle of the cloud, runs a
compass search (the best of six axis steps, the step halved when none improves) on 16 k points and
4° cells down to 0.25 m steps, then on 32 k points and 1° cells down to 5 cm steps, then on the
whole sample at 5 cm steps. Each evaluation is one parallel numba pass over the sample per
candidate; cells come from lookup tables on cos(zenith) and a diamond angle, so no arctangent is
taken. The Riegl scan of the tests lands within 5 cm.

The estimate is *convincing* when the cloud looks like one scan from there: dispersion at most
``MAX_DISPERSION``, hidden share at most ``MAX_HIDDEN``, and a minimum that is sharp (every
position 0.5 m away scores at least ``MIN_SHARPNESS`` times worse). A plot merged from several
positions fails the first test by far: from any single point, the other scanners' points pile
up. The rotation is not estimated: registered frames are levelled, so the pose keeps the file's
axes (identity rotation) and the zenith is measured from the file's +z.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numba as nb
import numpy as np

from .errors import ScannerPoseError
from .kernel_cache import ensure_fresh
from .scan import Scan

ensure_fresh()  # before a kernel is loaded from numba's cache (kernel_cache)

PROVENANCES = ("file", "given", "estimated")
"""``Scan.pose_provenance`` values: read from the file (or the file is in the scanner's own
frame), given by the user, estimated from the points."""

SAMPLE_POINTS = 49_152
COARSE_POINTS = 16_384
COARSE_CELL_DEG = 4.0
FINE_CELL_DEG = 1.0
MIDDLE_POINTS = 32_768
COARSE_MIN_STEP_M = 0.25
MIDDLE_MIN_STEP_M = 0.05
FINE_MIN_STEP_M = 0.03
SHELL_M = 0.5
HIDDEN_TOLERANCE = 0.2
HIDDEN_WEIGHT = 2.0
MAX_DISPERSION = 2.5
MAX_HIDDEN = 0.35
MIN_SHARPNESS = 1.02
MIN_COVERAGE_SR = 0.5
"""A scan sees at least this solid angle (a 40° × 40° window); from far away a cloud is a dot."""
MIN_POINTS = 2_000
"""Fewer points cannot tell a scanner position; the file's origin is then kept if it lies
within NEAR_M (or twice the points' extent) of their bounding box, else it must be given."""
NEAR_M = 10.0
MAX_EVALUATIONS = 400
HINT = "give the scanner position: --scanner-position X,Y,Z (API: scanner_position)"

_AXES = np.concatenate([np.eye(3), -np.eye(3)])


@dataclass
class PositionEstimate:
    """A scanner position and how scan-like the cloud looks from it.

    Attributes:
        position: (3,) float64 world coordinates (file coordinates + nothing: ``world_xyz``).
        score: dispersion + HIDDEN_WEIGHT * hidden at ``position`` (lower is more scan-like).
        convincing: the cloud looks like one scan taken from ``position`` (module docstring).
        seconds: wall time of the estimate or check.
        dispersion: excess dispersion of points per 1° (zenith, azimuth) cell (0 = even).
        coverage: solid angle (sr) of the cells holding points (4π = the whole sphere).
        hidden: share of sampled points hidden behind a nearer one in their cell.
        sharpness: lowest score 0.5 m away divided by ``score`` (> 1: a sharp minimum).
        evaluations: candidate positions scored.
        points: points sampled.
        reason: why it is not convincing ("" when it is).
    """

    position: np.ndarray
    score: float
    convincing: bool
    seconds: float
    dispersion: float = 0.0
    coverage: float = 0.0
    hidden: float = 0.0
    sharpness: float = 0.0
    evaluations: int = 0
    points: int = 0
    reason: str = ""

    def to_dict(self) -> dict[str, object]:
        """JSON-ready fields (manifest, ``info --json``, scan stats)."""
        return {
            "position": [float(v) for v in self.position],
            "score": round(float(self.score), 5),
            "convincing": bool(self.convincing),
            "seconds": round(float(self.seconds), 4),
            "dispersion": round(float(self.dispersion), 5),
            "coverage_sr": round(float(self.coverage), 4),
            "hidden": round(float(self.hidden), 5),
            "sharpness": round(float(self.sharpness), 4),
            "evaluations": int(self.evaluations),
            "points": int(self.points),
            "reason": self.reason,
        }


LUT_SIZE = 8192
"""Entries of the lookup tables that turn cos(zenith) and the diamond angle into cell indices."""


@nb.njit(cache=True, inline="always")
def _diamond(x: float, y: float) -> float:
    """A monotone stand-in for the azimuth: [0, 4) as atan2(y, x) mod 2π goes over [0, 2π)."""
    p = y / (abs(x) + abs(y))
    if x >= 0:
        return p if y >= 0 else 4.0 + p
    return 2.0 - p


@nb.njit(cache=True)
def _tables(cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Row boundaries in cos(zenith) (descending), column boundaries in diamond angle
    (ascending), and a lookup table for each giving a first guess of the index."""
    h = int(math.ceil(math.pi / cell))
    w = int(math.ceil(2 * math.pi / cell))
    cos_edge = np.empty(h + 1)
    for k in range(h + 1):
        cos_edge[k] = math.cos(min(k * cell, math.pi))
    cos_edge[h] = -1.0 - 1e-12
    dia_edge = np.empty(w + 1)
    for k in range(w + 1):
        a = min(k * cell, 2 * math.pi)
        dia_edge[k] = _diamond(math.cos(a), math.sin(a)) if k < w else 4.0 + 1e-12
    dia_edge[0] = 0.0
    row_lut = np.empty(LUT_SIZE + 1, dtype=np.int32)
    col_lut = np.empty(LUT_SIZE + 1, dtype=np.int32)
    row = 0
    col = 0
    for i in range(LUT_SIZE + 1):
        t = 1.0 - 2.0 * i / LUT_SIZE  # cos(zenith) at the bin's upper end
        while row + 1 < h and t <= cos_edge[row + 1]:
            row += 1
        row_lut[i] = row
        d = 4.0 * i / LUT_SIZE
        while col + 1 < w and d >= dia_edge[col + 1]:
            col += 1
        col_lut[i] = col
    return cos_edge, dia_edge, row_lut, col_lut


@nb.njit(cache=True, parallel=True)
def _likeness_kernel(pts: np.ndarray, centres: np.ndarray, cell: float, tol: float) -> np.ndarray:
    """(K, 3) float64 [excess dispersion, hidden share, solid angle covered (sr)] of (N, 3)
    float32 ``pts`` seen from each of the (K, 3) float64 ``centres`` (same frame) on
    (zenith, azimuth) cells of ``cell`` rad (cell indices from lookup tables, no arctangent)."""
    k = centres.shape[0]
    n = pts.shape[0]
    cos_edge, dia_edge, row_lut, col_lut = _tables(cell)
    h = len(cos_edge) - 1
    w = len(dia_edge) - 1
    far = (1.0 + tol) ** 2
    area = np.empty(h)  # solid angle of one cell of each row
    for row in range(h):
        area[row] = cell * (math.cos(row * cell) - math.cos(min((row + 1) * cell, math.pi)))
    out = np.full((k, 3), np.inf)
    out[:, 2] = 0.0
    for c in nb.prange(k):
        count = np.zeros(h * w, dtype=np.int32)
        nearest = np.full(h * w, np.inf, dtype=np.float32)
        where = np.empty(n, dtype=np.int32)
        dist2 = np.empty(n, dtype=np.float32)
        cx, cy, cz = centres[c, 0], centres[c, 1], centres[c, 2]
        used = 0
        occupied = 0
        squares = 0.0
        covered = 0.0
        for i in range(n):
            x = pts[i, 0] - cx
            y = pts[i, 1] - cy
            z = pts[i, 2] - cz
            r2 = x * x + y * y + z * z
            if r2 == 0.0:
                where[i] = -1
                continue
            t = z / math.sqrt(r2)
            row = row_lut[int((1.0 - t) * (0.5 * LUT_SIZE))]
            while row + 1 < h and t <= cos_edge[row + 1]:
                row += 1
            while row > 0 and t > cos_edge[row]:
                row -= 1
            if x == 0.0 and y == 0.0:
                col = 0
            else:
                d = _diamond(x, y)
                col = col_lut[min(int(d * (0.25 * LUT_SIZE)), LUT_SIZE)]
                while col + 1 < w and d >= dia_edge[col + 1]:
                    col += 1
                while col > 0 and d < dia_edge[col]:
                    col -= 1
            p = row * w + col
            v = count[p]
            if v == 0:
                occupied += 1
                covered += area[row]
            squares += 2 * v + 1  # (v + 1)^2 - v^2
            count[p] = v + 1
            if r2 < nearest[p]:
                nearest[p] = r2
            where[i] = p
            dist2[i] = r2
            used += 1
        if used == 0:
            continue
        hidden = 0
        for i in range(n):
            p = where[i]
            if p >= 0 and dist2[i] > nearest[p] * far:
                hidden += 1
        out[c, 0] = occupied * squares / (used * used) - occupied / used
        out[c, 1] = hidden / used
        out[c, 2] = covered
    return out


def _likeness(pts: np.ndarray, centres: np.ndarray, cell_deg: float) -> np.ndarray:
    """(K, 3) [dispersion, hidden, covered sr] of ``pts`` seen from each of ``centres``."""
    stats = _likeness_kernel(
        pts, np.ascontiguousarray(centres, dtype=np.float64).reshape(-1, 3),
        math.radians(cell_deg), HIDDEN_TOLERANCE,
    )  # fmt: skip
    return stats


def _score(stats: np.ndarray) -> np.ndarray:
    """(K,) dispersion + HIDDEN_WEIGHT * hidden, raised by 10 where the points cover less than
    MIN_COVERAGE_SR (from far away a cloud is one evenly filled cell: never the answer)."""
    score = stats[:, 0] + HIDDEN_WEIGHT * stats[:, 1]
    return np.asarray(np.where(stats[:, 2] < MIN_COVERAGE_SR, score + 10.0, score))


@dataclass
class _Search:
    """One compass search's state (positions relative to the sample's mean)."""

    pts: np.ndarray
    cell_deg: float
    evaluations: int = 0

    def scores(self, centres: np.ndarray) -> np.ndarray:
        self.evaluations += len(centres)
        return _score(_likeness(self.pts, centres, self.cell_deg))

    def run(self, start: np.ndarray, step: float, min_step: float) -> np.ndarray:
        """Compass search from ``start``: the best of the six axis steps while it improves,
        else half the step, down to ``min_step``. The six candidates are scored in one
        parallel pass."""
        centre = np.asarray(start, dtype=np.float64)
        best = float(self.scores(centre[None])[0])
        while step >= min_step and self.evaluations < MAX_EVALUATIONS:
            around = centre + step * _AXES
            f = self.scores(around)
            j = int(np.argmin(f))
            if f[j] < best:
                centre, best = around[j], float(f[j])
            else:
                step /= 2
        return centre


def _sample(scan: Scan, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) float32 sample relative to its mean, and that mean (3,) float64 in world."""
    n = len(scan)
    rng = np.random.default_rng(seed)
    if n > SAMPLE_POINTS:
        index = rng.choice(n, SAMPLE_POINTS, replace=False)  # shuffled: a prefix is random too
        local = scan.xyz[index].astype(np.float64)
    else:
        local = scan.xyz[rng.permutation(n)].astype(np.float64)
    mean = local.mean(axis=0)
    return np.ascontiguousarray(local - mean, dtype=np.float32), mean + scan.offset


def _finish(
    pts: np.ndarray,
    centre: np.ndarray,
    reference: np.ndarray,
    started: float,
    evaluations: int,
    min_sharpness: float,
) -> PositionEstimate:
    """Score ``centre`` (relative to ``reference``) and its 0.5 m shell on the fine cells."""
    stats = _likeness(pts, np.vstack([centre, centre + SHELL_M * _AXES]), FINE_CELL_DEG)
    scores = _score(stats)
    dispersion, hidden, covered = (float(v) for v in stats[0])
    score = float(scores[0])
    sharpness = float(scores[1:].min() / score) if score > 0 else math.inf
    reason = ""
    if covered < MIN_COVERAGE_SR:
        reason = (
            f"the points cover {covered:.2g} sr seen from there (a scan covers at least "
            f"{MIN_COVERAGE_SR:g} sr): the scanner is not there"
        )
    elif dispersion > MAX_DISPERSION:
        reason = (
            f"the points are not spread like one scan's from any position (dispersion "
            f"{dispersion:.2f} > {MAX_DISPERSION:g}): a merged plot or not a scan"
        )
    elif hidden > MAX_HIDDEN:
        reason = (
            f"{100 * hidden:.0f}% of the points lie behind nearer ones from the best position "
            f"(at most {100 * MAX_HIDDEN:.0f}% for one scan)"
        )
    elif sharpness < min_sharpness:
        reason = "no position stands out as the scanner's (flat score)"
    return PositionEstimate(
        position=np.asarray(centre, dtype=np.float64) + reference,
        score=score,
        convincing=not reason,
        seconds=time.perf_counter() - started,
        dispersion=dispersion,
        coverage=covered,
        hidden=hidden,
        sharpness=sharpness,
        evaluations=evaluations + len(stats),
        points=len(pts),
        reason=reason,
    )


def _too_few(scan: Scan) -> str:
    return (
        f"{len(scan):,} points are too few to tell where the scanner stood "
        f"(at least {MIN_POINTS:,})"
    )


def check_position(
    scan: Scan, position: Sequence[float] | np.ndarray, *, seed: int = 0
) -> PositionEstimate:
    """How scan-like ``scan`` looks from ``position`` ((3,) world coordinates), no search.

    Convincing here asks the dispersion and hidden limits and that no position 0.5 m away
    scores better (the file's origin of a scanner-frame file passes; a shallow minimum, as in
    open scenes, is enough).
    """
    started = time.perf_counter()
    pts, reference = _sample(scan, seed)
    centre = np.asarray(position, dtype=np.float64).reshape(3) - reference
    out = _finish(pts, centre, reference, started, 0, 1.0)
    if len(scan) < MIN_POINTS:
        out.convincing, out.reason = False, _too_few(scan)
    return out


def estimate_scanner_position(scan: Scan, *, seed: int = 0) -> PositionEstimate:
    """The scanner position (world coordinates) that makes ``scan`` look most like one scan.

    Deterministic for a given ``seed``. See the module docstring for the method and for when the
    result is ``convincing``; an unconvincing result is returned, not raised.
    """
    started = time.perf_counter()
    pts, reference = _sample(scan, seed)
    if len(scan) < MIN_POINTS:
        out = _finish(pts, np.zeros(3), reference, started, 0, MIN_SHARPNESS)
        out.convincing, out.reason = False, _too_few(scan)
        return out
    coarse = _Search(pts[:COARSE_POINTS], COARSE_CELL_DEG)
    lo, mid, hi = np.percentile(pts, [2, 50, 98], axis=0)
    seeds = np.array([[mid[0], mid[1], lo[2] + h] for h in (1.5, 4.0)] + [[mid[0], mid[1], mid[2]]])
    start = seeds[int(np.argmin(coarse.scores(seeds)))]
    step = float(np.clip((hi - lo).max() / 8, 4 * COARSE_MIN_STEP_M, 20.0))
    centre = coarse.run(start, step, COARSE_MIN_STEP_M)
    middle = _Search(pts[:MIDDLE_POINTS], FINE_CELL_DEG)
    centre = middle.run(centre, COARSE_MIN_STEP_M, MIDDLE_MIN_STEP_M)
    fine = _Search(pts, FINE_CELL_DEG)
    centre = fine.run(centre, MIDDLE_MIN_STEP_M, FINE_MIN_STEP_M)
    evaluations = coarse.evaluations + middle.evaluations + fine.evaluations
    return _finish(pts, centre, reference, started, evaluations, MIN_SHARPNESS)


def _box_gap(scan: Scan, position: np.ndarray) -> tuple[float, float]:
    """(distance from ``position`` to the points' bounding box, the box's diagonal), metres."""
    lo = scan.xyz.min(axis=0).astype(np.float64) + scan.offset
    hi = scan.xyz.max(axis=0).astype(np.float64) + scan.offset
    gap = np.maximum(0.0, np.maximum(lo - position, position - hi))
    return float(np.linalg.norm(gap)), float(np.linalg.norm(hi - lo))


def _near_points(scan: Scan, position: np.ndarray) -> bool:
    """A tiny cloud's origin is kept when it lies among or beside its points."""
    gap, diagonal = _box_gap(scan, position)
    return gap <= max(NEAR_M, 2 * diagonal)


def _with_position(scan: Scan, position: np.ndarray, provenance: str) -> Scan:
    pose = np.eye(4)
    pose[:3, 3] = position
    return replace(scan, pose=pose, pose_provenance=provenance, pose_estimate=None)


def parse_position(
    text: str | Sequence[float], *, source: str = "--scanner-position"
) -> np.ndarray:
    """(3,) float64 from ``"X,Y,Z"`` or three numbers; ScannerPoseError when malformed."""
    try:
        values = (
            [float(v) for v in text.replace(";", ",").split(",")]
            if isinstance(text, str)
            else [float(v) for v in text]
        )
    except (TypeError, ValueError):
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ScannerPoseError(
            f"{source} {text!r} is not three finite numbers X,Y,Z",
            hint="file coordinates of the scanner, e.g. 512345.2,6543210.8,123.4",
        )
    return np.asarray(values, dtype=np.float64)


def resolve_scanner_pose(scan: Scan, *, given: Sequence[float] | None = None) -> Scan:
    """A copy of ``scan`` with ``pose`` and ``pose_provenance`` settled.

    - ``given`` (X, Y, Z in file coordinates): the pose translation, identity rotation; "given".
    - a pose read from the file (provenance "file"): kept.
    - the file's own origin (the pose's translation) already looks like the scanner's
      (scanner-frame files: most TLS exports, KITTI, synthetic scans): kept, "file".
    - else the estimate, "estimated", when convincing; otherwise ScannerPoseError.
    """
    if given is not None:
        position = parse_position(given)
        gap, diagonal = _box_gap(scan, position)
        if gap > max(1000.0, 10 * diagonal):
            raise ScannerPoseError(
                f"the scanner position given is {gap / 1000:,.1f} km from the points",
                path=scan.source or None,
                hint="give it in the file's coordinates (same frame and offset as the points)",
            )
        return _with_position(scan, position, "given")
    if scan.pose_provenance == "file":
        return scan
    origin = scan.scanner_position
    if len(scan) < MIN_POINTS:
        if _near_points(scan, origin):
            return replace(scan, pose_provenance="file")
        raise ScannerPoseError(_too_few(scan), path=scan.source or None, hint=HINT)
    if check_position(scan, origin).convincing:
        return replace(scan, pose_provenance="file")
    estimate = estimate_scanner_position(scan)
    if not estimate.convincing:
        raise ScannerPoseError(
            f"no scanner position found: {estimate.reason}",
            path=scan.source or None,
            hint=HINT,
        )
    out = _with_position(scan, estimate.position, "estimated")
    out.pose_estimate = estimate.to_dict()
    out.report = replace(
        scan.report,
        notes=[
            *scan.report.notes,
            f"scanner position estimated from the points in {estimate.seconds:.2f} s "
            f"(score {estimate.score:.3f})",
        ],
    )
    return out
