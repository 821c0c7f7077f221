"""Label files at the door: PNG masks decoded and checked against the scan's grid and class
schema (whole masks and the patches of a compact save; the class ids of a pixel list), PNG
encoding, and the ETag / If-Match of a label version."""

from __future__ import annotations

import io
import re
import struct
import zlib

import numpy as np
from PIL import Image, UnidentifiedImageError

from spherelabel.scan import UNLABELLED

from ..errors import Invalid, PreconditionRequired

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_IF_MATCH = re.compile(r'^\s*(?:W/)?"?v?(\d{1,9})(?:-[0-9a-f]*)?"?\s*$')


def etag(version: int, mask_sha256: str | None) -> str:
    """The ETag of a label version: changes with the version and with its content."""
    return f'"v{version}-{(mask_sha256 or "none")[:12]}"'


def parse_if_match(value: str | None) -> int:
    """The base version named by If-Match (``"v3-…"``, ``v3`` or ``3``; 0 = no labels yet)."""
    if value is None:
        raise PreconditionRequired(
            "send If-Match with the label version the mask was based on (0 for the first save)",
            hint='the ETag of GET …/labels, e.g. If-Match: "v3-0123456789ab"',
        )
    m = _IF_MATCH.match(value)
    if m is None:
        raise Invalid(f"If-Match {value!r} names no label version", code="bad_if_match")
    return int(m.group(1))


def encode_png(image: np.ndarray) -> bytes:
    """A single-channel uint8 image as an 8-bit grey PNG, written here rather than by Pillow.

    Every save stores its whole mask, so this is on the save path: each row takes PNG's "Up"
    filter (the difference to the row above: zero wherever a mask region goes on) and zlib's
    run-length strategy, about a third of Pillow's adaptive filtering at compress level 1 on a
    540 × 1440 mask, and smaller.

    Args:
        image: (H, W) uint8 (or bool) values.
    """
    img = np.ascontiguousarray(image, dtype=np.uint8)
    if img.ndim != 2 or img.size == 0:
        raise ValueError(f"encode_png takes a non-empty (H, W) image, got shape {img.shape}")
    h, w = img.shape
    rows = np.empty((h, w + 1), dtype=np.uint8)
    rows[:, 0] = 2  # filter type Up (the first row's "above" is zeros)
    rows[0, 1:] = img[0]
    np.subtract(img[1:], img[:-1], out=rows[1:, 1:])
    z = zlib.compressobj(1, zlib.DEFLATED, 15, 9, zlib.Z_RLE)
    data = z.compress(rows.data) + z.flush()
    header = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)  # 8-bit greyscale, no interlace
    return _PNG_SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", data) + _chunk(b"IEND", b"")


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _open_png(
    data: bytes, shape: tuple[int, int], what: str, *, patch: bool = False
) -> tuple[np.ndarray, list[int]]:
    """(H, W) uint8 values of a single-channel PNG and their 256-bin histogram (Pillow's, in C:
    a third of numpy's bincount on a 540 × 1440 mask). ``patch``: any size up to ``shape``."""
    h, w = shape
    _check_header(data, shape, what, patch=patch)
    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.format != "PNG":
                raise Invalid(
                    f"the {what} must be a PNG, got {img.format}", code="unsupported_format"
                )
            if (img.size != (w, h)) if not patch else (img.size[0] > w or img.size[1] > h):
                raise Invalid(
                    f"the {what} is {img.size[0]}×{img.size[1]} pixels, the scan's grid is {w}×{h}",
                    code="wrong_size",
                    expected=[h, w],
                )
            if img.mode not in ("L", "P", "1"):
                raise Invalid(
                    f"the {what} must be 8-bit single-channel (class ids), got mode {img.mode}",
                    code="wrong_mode",
                )
            grey = img.convert("L") if img.mode == "1" else img
            grey.load()
            return np.asarray(grey, dtype=np.uint8), grey.histogram()[:256]
    except Image.DecompressionBombError:  # another format claiming a huge size
        detail = f"the {what} claims more pixels than any scan grid"
        raise Invalid(detail, code="wrong_size") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise Invalid(f"the {what} is not a readable PNG: {exc}", code="corrupt_file") from None


def _check_header(data: bytes, shape: tuple[int, int], what: str, *, patch: bool) -> None:
    """422 for a PNG whose header names another size than the scan's grid (``patch``: a larger
    one), read from the IHDR bytes before Pillow sees the file (a header claiming 100000 × 100000
    is a decompression bomb: Pillow would refuse it with an error of its own, or allocate it)."""
    if data[:8] != _PNG_SIGNATURE or len(data) < 24 or data[12:16] != b"IHDR":
        return  # not a PNG: Pillow names the format (or fails to read it) below
    w, h = struct.unpack(">II", data[16:24])
    if patch and h <= shape[0] and w <= shape[1]:
        return
    if patch or (h, w) != shape:
        raise Invalid(
            f"the {what} is {w}×{h} pixels, the scan's grid is {shape[1]}×{shape[0]}",
            code="wrong_size",
            expected=list(shape),
        )


def decode_mask(
    data: bytes, *, shape: tuple[int, int], num_classes: int
) -> tuple[np.ndarray, list[int]]:
    """(H, W) uint8 class ids from a PNG and their 256-bin histogram; unknown ids (not 0..K-1,
    not 255) -> 422."""
    mask, counts = _open_png(data, shape, "mask")
    _check_ids(counts, num_classes)
    return mask, counts


def storable_png(data: bytes) -> bytes | None:
    """``data`` itself if it is already the stored form (8-bit grey PNG), else None (re-encode).

    Call after ``decode_mask`` accepted it; saves re-encoding the common upload.
    """
    with Image.open(io.BytesIO(data)) as img:
        return data if img.mode == "L" and img.format == "PNG" else None


def class_counts(mask: np.ndarray) -> list[int]:
    """The 256-bin histogram of a (H, W) uint8 mask."""
    return Image.fromarray(np.ascontiguousarray(mask, dtype=np.uint8), mode="L").histogram()


def _check_ids(counts: list[int], num_classes: int, what: str = "mask") -> None:
    bad = [i for i, n in enumerate(counts) if n and i >= num_classes and i != UNLABELLED]
    if bad:
        raise Invalid(
            f"unknown class id(s) {bad[:10]} in the {what}: the schema has ids 0..{num_classes - 1}"
            f" (255 = unlabelled)",
            code="unknown_class",
            class_ids=[int(b) for b in bad[:10]],
        )


def check_class_ids(values: np.ndarray, *, num_classes: int, what: str) -> None:
    """422 for class ids in ``values`` (any shape, uint8) that are not 0..K-1 or 255."""
    _check_ids(np.bincount(values.ravel(), minlength=256).tolist(), num_classes, what)


def decode_verified(data: bytes, *, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool from a PNG where any non-zero value means verified."""
    return _open_png(data, shape, "verified mask")[0] > 0


def decode_patch(
    data: bytes, *, shape: tuple[int, int], num_classes: int | None, what: str
) -> np.ndarray:
    """(h, w) uint8 values of a single-channel PNG of at most the grid's ``shape`` (a compact
    save's changed region); ``num_classes``: check class ids, None for a verified patch."""
    values, counts = _open_png(data, shape, what, patch=True)
    if num_classes is not None:
        _check_ids(counts, num_classes, what)
    return values
