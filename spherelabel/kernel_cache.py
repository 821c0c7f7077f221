"""Keeping numba's on-disk kernel cache (``cache=True``) in step with the package's sources.

numba keys a cached kernel on its own file's timestamp only, yet a kernel embeds what it calls
from other modules (the features kernel inlines spherelabel.search, .neighbours and .eigen): after
an edit of one of those, the old machine code would run. So every kernel module calls
``check_sources()`` at import: when the digest of all kernel sources differs from the one stamped
in ``__pycache__``, every cached kernel of the package is dropped and recompiled on first use.
Installs rewrite every file (numba's own key changes too); this guards edits in a checkout.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from functools import cache
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
KERNEL_MODULES = (
    "covariance",
    "eigen",
    "neighbours",
    "pixel_kernels",
    "projection",
    "scanner_pose",
    "search",
    "tiles",
    "vote",
)
"""Every module of the package with ``@nb.njit(cache=True)`` kernels (a test keeps it complete)."""
STAMP = "numba-sources.sha256"


def sources_digest(package: Path = PACKAGE) -> str:
    h = hashlib.sha256()
    for name in KERNEL_MODULES:
        h.update(name.encode() + b"\0" + (package / f"{name}.py").read_bytes())
    return h.hexdigest()


def check_sources(package: Path) -> bool:
    """Drop ``package``'s cached kernels if any kernel source changed; True if it did.

    A read-only install (numba then caches elsewhere) is left alone."""
    folder = package / "__pycache__"
    digest = sources_digest(package)
    try:
        if (folder / STAMP).read_text() == digest:
            return False
    except OSError:
        pass  # no stamp yet: a first run, or caches of unknown sources
    try:
        folder.mkdir(exist_ok=True)
        for path in [*folder.glob("*.nbi"), *folder.glob("*.nbc")]:
            path.unlink(missing_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".stamp-")
        with os.fdopen(fd, "w") as fh:
            fh.write(digest)
        os.replace(tmp, folder / STAMP)
    except OSError:
        return False
    return True


@cache
def ensure_fresh() -> bool:
    """``check_sources`` of this package, once per process."""
    return check_sources(PACKAGE)


STAGE1_MODULES = ("covariance", "neighbours", "pixel_kernels", "projection", "search")
"""Kernel modules a plain ``spherelabel project`` compiles."""
WARM_MODULES = (*STAGE1_MODULES, "vote")
"""Kernel modules setup compiles: Stage 1's and the kNN vote's (``vote.warm_up``)."""


def is_warm(package: Path = PACKAGE) -> bool:
    """True when the cache holds kernels of every module setup warms, from these sources."""
    folder = package / "__pycache__"
    try:
        if (folder / STAMP).read_text() != sources_digest(package):
            return False
    except OSError:
        return False
    return all(any(folder.glob(f"{name}.*.nbi")) for name in WARM_MODULES)


if __name__ == "__main__":  # `python -m spherelabel.kernel_cache`: exit 0 when warm (setup asks)
    raise SystemExit(0 if is_warm() else 1)
