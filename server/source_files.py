"""A scan's uploaded source file, opened the one way every reader does: a link to the stored
blob under the name it was uploaded with (the readers tell the format by its suffix), read with
``spherelabel.io``. Ingest, Stage 3 (refine, export) and the project report all read it here."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from spherelabel.errors import ScanReadError

from .storage import Storage

if TYPE_CHECKING:
    from spherelabel.scan import Scan as CloudScan
    from spherelabel.schemas import ClassSchema


def link_source(storage: Storage, sha256: str, folder: Path, name: str) -> Path:
    """``folder/name`` linked to blob ``sha256`` (kept if it is there already)."""
    folder.mkdir(parents=True, exist_ok=True)
    link = folder / name
    if not link.is_symlink():
        os.symlink(storage.path(sha256), link)
    return link


def read_source_scan(
    path: Path, *, fmt: str, index: int, schema: ClassSchema | None = None
) -> CloudScan:
    """Scan ``index`` of the linked source file ``path`` (ScanReadError when it holds fewer)."""
    from spherelabel.io import read_scans

    scans = read_scans(path, fmt=fmt, schema=schema)
    if index >= len(scans):
        raise ScanReadError(f"the file holds {len(scans)} scans, not {index + 1}")
    return scans[index]
