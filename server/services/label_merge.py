"""Three-way merge of label saves, and the compact save bodies (a patch of the changed region, a
list of pixels).

A save names its base version. When others saved since, the pixels the save changed against its
base are laid onto the current head, provided the head did not change the same pixels to
something else since that base: only those pixels are a conflict (409 with their count and box).
A pixel both sides set to the same class is no conflict. The verified mask merges the same way;
a bool flipped on both sides has flipped to the same value, so it never conflicts.
"""

from __future__ import annotations

import numpy as np

from ..errors import Conflict, Invalid


class MergeConflict(Conflict):
    """409: both sides changed some pixels differently since the save's base version."""

    code = "merge_conflict"


def bounding_region(select: np.ndarray) -> dict[str, int]:
    """The half-open box {row0, col0, row1, col1} around the True pixels of a (H, W) bool."""
    rows = np.flatnonzero(select.any(axis=1))
    cols = np.flatnonzero(select.any(axis=0))
    return {
        "row0": int(rows[0]),
        "col0": int(cols[0]),
        "row1": int(rows[-1]) + 1,
        "col1": int(cols[-1]) + 1,
    }


def three_way(
    base: np.ndarray,
    ours: np.ndarray,
    head: np.ndarray,
    *,
    scan_id: int,
    base_version: int,
    head_version: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The head with the pixels ``ours`` changed against ``base``, and the flat indices of those
    pixels ((n,) int64 into the raveled grid).

    Args:
        base, ours, head: (H, W) uint8 class ids (255 = unlabelled): the version the save started
            from, the saved mask, the current head.

    Raises MergeConflict where both changed a pixel since ``base`` and disagree on its class.
    """
    # one full comparison, then only the pixels this save changed (a stroke is a small part)
    mine = np.flatnonzero(ours.ravel() != base.ravel())
    at_base, at_ours, at_head = base.ravel()[mine], ours.ravel()[mine], head.ravel()[mine]
    clash_at = mine[(at_head != at_base) & (at_ours != at_head)]
    n_clash = int(clash_at.size)
    if n_clash:
        clash = np.zeros(base.shape, dtype=bool)
        clash.ravel()[clash_at] = True
        region = bounding_region(clash)
        raise MergeConflict(
            f"{n_clash} pixel(s) were changed differently since your base version {base_version}"
            f" (scan {scan_id} is at label version {head_version}), inside rows"
            f" {region['row0']}–{region['row1'] - 1},"
            f" columns {region['col0']}–{region['col1'] - 1}:"
            " reload, decide those pixels and save again",
            current_version=head_version,
            base_version=base_version,
            conflict_pixels=n_clash,
            conflict_region=region,
        )
    merged = head.copy()
    merged.ravel()[mine] = at_ours
    return merged, mine


def merge_verified(base: np.ndarray, ours: np.ndarray, head: np.ndarray) -> np.ndarray:
    """The head's verified pixels with the flips ``ours`` made against ``base`` ((H, W) bool)."""
    mine = ours != base
    merged = head.copy()
    merged[mine] = ours[mine]
    return merged


def patch_index(
    shape: tuple[int, int], patch_shape: tuple[int, int], row0: int, col0: int
) -> tuple[slice, np.ndarray]:
    """(rows, cols) indexing the grid where a patch with top-left (row0, col0) lies; columns past
    the grid's width wrap around (periodic azimuth). 422 if it does not fit."""
    h, w = shape
    ph, pw = patch_shape
    if row0 < 0 or col0 < 0 or row0 + ph > h or col0 >= w or pw > w:
        raise Invalid(
            f"a {pw}×{ph} patch at row {row0}, column {col0} does not fit the {w}×{h} grid"
            " (rows must fit; columns may wrap past the width once)",
            code="bad_region",
        )
    return slice(row0, row0 + ph), (np.arange(col0, col0 + pw) % w)


def apply_patch(base: np.ndarray, patch: np.ndarray, row0: int, col0: int) -> np.ndarray:
    """A copy of ``base`` ((H, W)) with ``patch`` ((h, w), same dtype) written at (row0, col0)."""
    rows, cols = patch_index(base.shape, patch.shape, row0, col0)
    out = base.copy()
    out[rows, cols] = patch
    return out


def pixel_index(shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Flat indices ((n,) int64 into the raveled grid) of the pixels (rows[i], cols[i]); 422
    naming the first pixel off the grid (no wrap: a pixel list names each column itself).

    Args:
        rows, cols: (n,) int64, n >= 1.
    """
    for name, values, size in (("row", rows, shape[0]), ("column", cols, shape[1])):
        off = np.flatnonzero((values < 0) | (values >= size))
        if off.size:
            i = int(off[0])
            raise Invalid(
                f"pixel {i} has {name} {int(values[i])}: the grid has {size} {name}s"
                f" (0..{size - 1}; columns do not wrap in a pixel list)",
                code="bad_pixel",
                index=i,
            )
    return rows * shape[1] + cols


def check_unique(at: np.ndarray, values: np.ndarray, shape: tuple[int, int], what: str) -> None:
    """422 if a pixel is listed twice with different ``values`` (twice with the same is fine).

    Args:
        at: (n,) int64 flat pixel indices (``pixel_index``); values: (n,) their new values.
    """
    order = np.argsort(at, kind="stable")
    at_sorted, by_pixel = at[order], values[order]
    clash = np.flatnonzero((at_sorted[1:] == at_sorted[:-1]) & (by_pixel[1:] != by_pixel[:-1]))
    if clash.size:
        k = clash[np.argmin(order[clash + 1])]  # the clash whose second entry comes first
        first, second = int(order[k]), int(order[k + 1])
        row, col = divmod(int(at[first]), shape[1])
        raise Invalid(
            f"pixel (row {row}, column {col}) is listed twice with different {what}"
            f" ({int(values[first])} at {first}, {int(values[second])} at {second})",
            code="duplicate_pixel",
            index=second,
        )


def apply_pixels(base: np.ndarray, at: np.ndarray, values: np.ndarray) -> np.ndarray:
    """A copy of ``base`` ((H, W)) with ``values`` ((n,), its dtype) at flat indices ``at``."""
    out = base.copy()
    np.put(out, at, values)
    return out
