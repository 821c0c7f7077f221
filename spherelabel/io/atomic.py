"""Atomic file output: a writer never leaves a half-written file behind.

The data go to a hidden temporary file in the target's folder, are flushed to disk (fsync), and
only then renamed over the target (``os.replace`` is atomic on one filesystem). On any error the
temporary file is removed and the target is untouched.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from ..errors import SphereLabelError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_output(path: Path) -> Iterator[BinaryIO]:
    """Yield a binary file handle whose content replaces ``path`` only if the block succeeds."""
    folder = path.parent
    if not folder.is_dir():
        raise SphereLabelError(
            "cannot write: the folder does not exist", path=path, hint="create the folder first"
        )
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=folder)
    except OSError as exc:
        raise SphereLabelError(f"cannot write: {exc.strerror}", path=path) from exc
    tmp = Path(tmp_name)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; a written scan gets the usual mode
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
