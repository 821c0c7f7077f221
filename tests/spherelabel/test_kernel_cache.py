"""numba's kernel cache is dropped when any kernel source changes (spherelabel.kernel_cache)."""

from __future__ import annotations

import shutil
from pathlib import Path

from spherelabel import kernel_cache
from spherelabel.kernel_cache import KERNEL_MODULES, PACKAGE, STAMP, check_sources


def test_every_module_with_cached_kernels_is_listed_and_checks() -> None:
    with_kernels = {p.stem for p in PACKAGE.glob("*.py") if "cache=True" in p.read_text()} - {
        "kernel_cache"
    }
    assert with_kernels == set(KERNEL_MODULES)
    for name in KERNEL_MODULES:
        assert "ensure_fresh()" in (PACKAGE / f"{name}.py").read_text(), name


def _copy_package(tmp_path: Path) -> Path:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    for name in KERNEL_MODULES:
        shutil.copy(PACKAGE / f"{name}.py", pkg / f"{name}.py")
    return pkg


def _fake_caches(pkg: Path) -> list[Path]:
    (pkg / "__pycache__").mkdir(exist_ok=True)
    paths = [
        pkg / "__pycache__" / n for n in ("covariance.k-1.py311.nbi", "covariance.k-1.py311.1.nbc")
    ]
    for p in paths:
        p.write_bytes(b"machine code")
    return paths


def test_an_edit_of_a_callee_drops_the_cached_kernels(tmp_path: Path) -> None:
    pkg = _copy_package(tmp_path)
    first = _fake_caches(pkg)
    assert check_sources(pkg)  # no stamp: caches of unknown sources go
    assert not any(p.exists() for p in first)
    assert (pkg / "__pycache__" / STAMP).read_text() == kernel_cache.sources_digest(pkg)

    again = _fake_caches(pkg)  # numba compiled and cached anew
    assert not check_sources(pkg)  # nothing changed: the cache stays
    assert all(p.exists() for p in again)

    search = pkg / "search.py"
    search.write_text(search.read_text() + "\n# an edit\n")  # covariance.py itself is unchanged
    assert check_sources(pkg)
    assert not any(p.exists() for p in again)


def test_a_cache_folder_that_cannot_be_written_is_no_error(tmp_path: Path) -> None:
    pkg = _copy_package(tmp_path)
    (pkg / "__pycache__").write_text("not a folder")  # as good as read-only, even for root
    assert not check_sources(pkg)


def test_warm_means_setup_kernels_cached_from_these_sources(tmp_path: Path) -> None:
    pkg = _copy_package(tmp_path)
    assert not kernel_cache.is_warm(pkg)  # nothing compiled yet
    check_sources(pkg)  # the stamp of these sources
    for name in kernel_cache.WARM_MODULES[:-1]:
        (pkg / "__pycache__" / f"{name}.k-1.py311.nbi").write_bytes(b"index")
    assert not kernel_cache.is_warm(pkg)  # one module still uncompiled
    last = kernel_cache.WARM_MODULES[-1]
    (pkg / "__pycache__" / f"{last}.k-1.py311.nbi").write_bytes(b"index")
    assert kernel_cache.is_warm(pkg)
    (pkg / "eigen.py").write_text((pkg / "eigen.py").read_text() + "\n# an edit\n")
    assert not kernel_cache.is_warm(pkg)  # the stamp no longer matches: setup compiles again
