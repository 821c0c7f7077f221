"""The focus channel's store: the latest region and pixel focus of each scan, in a JSON file.

``DATA_DIR/focus/<scan_id>.json`` holds ``{"seq": n, "region": {...} | null, "pixel": {...} |
null}``. Why a file and not a table: focus is ephemeral UI state (only the latest of each kind
matters, losing it costs nothing), it must be shared by every uvicorn worker (so not memory), and
a table would need a migration while another one is being written. Writers serialise on an
``flock`` of ``<scan_id>.lock`` (so ``seq`` never repeats across workers) and publish with an
atomic rename, so readers never see a half-written file and need no lock.
"""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..schemas.focus import FocusCreate, FocusKind, FocusRead


def focus_dir(data_dir: Path) -> Path:
    folder = Path(data_dir) / "focus"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _read(path: Path) -> dict[str, Any]:
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        return data
    except (OSError, json.JSONDecodeError):
        return {"seq": 0}


def post_focus(data_dir: Path, *, scan_id: int, user: str, focus: FocusCreate) -> FocusRead:
    """Record ``focus`` as the scan's latest of its kind, with the next sequence number."""
    folder = focus_dir(data_dir)
    path = folder / f"{scan_id}.json"
    with (folder / f"{scan_id}.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        state = _read(path)
        row = FocusRead(
            **focus.model_dump(),
            seq=int(state.get("seq", 0)) + 1,
            scan_id=scan_id,
            user=user,
            created_at=datetime.now(UTC),
        )
        state["seq"] = row.seq
        state[row.kind] = row.model_dump(mode="json")
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{scan_id}-")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(state, fh)
        os.replace(tmp, path)
    return row


def latest_focus(
    data_dir: Path, *, scan_id: int, kind: FocusKind, after: int = 0
) -> FocusRead | None:
    """The scan's latest focus of ``kind`` if its ``seq`` is above ``after``, else None."""
    entry = _read(focus_dir(data_dir) / f"{scan_id}.json").get(kind)
    if not entry or int(entry.get("seq", 0)) <= after:
        return None
    return FocusRead.model_validate(entry)
