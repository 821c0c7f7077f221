"""Presence: who has a scan open in the annotate view and who is painting it, from heartbeats.

Each open annotate view sends a heartbeat every few seconds; it is a small file per user in the
scan's folder of the storage cache (overwritten, never an accumulating log), so every server
process and replica sharing the data dir sees it, and no table is needed; a folder per scan keeps
the streams' polls (``present``) from listing the cache's rendered layers. A heartbeat older than
``STALE_S`` means the person left. The cache may be emptied at any time: presence is advisory.

A view may name itself (``view``) in its heartbeats and its leave: a leave then leaves a marker,
so a heartbeat of that view that the server handles after the leave (sent before it, delayed on
the way) takes itself back instead of bringing the person back for ``STALE_S``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

from ..storage import Storage

STALE_S = 30.0  # a view beats every few seconds: this long without one, the person has left
PAINTING_S = 15.0  # painted within this long before the heartbeat: shown as painting
LEFT_KEEP_S = 2 * STALE_S  # a left view's marker outlives any heartbeat of it still on its way


@dataclass(frozen=True)
class Present:
    user_id: int
    user: str
    painting: bool
    seen_s: float  # seconds since the last heartbeat


def _folder(scan_id: int) -> str:
    return f"presence-{scan_id}"


def _left(view: str) -> str:
    return f"left-{view}"


def beat(
    storage: Storage,
    *,
    scan_id: int,
    user_id: int,
    user: str,
    painted_s_ago: float | None,
    view: str | None = None,
) -> None:
    """Record that ``user`` has the scan open (``painted_s_ago``: since their last edit), unless
    their ``view`` has already left."""
    painting = painted_s_ago is not None and painted_s_ago <= PAINTING_S
    body = {"user_id": user_id, "user": user, "painting": painting, "at": time.time()}
    folder = _folder(scan_id)
    written = storage.put_cache(f"{user_id}.json", json.dumps(body).encode(), folder=folder)
    # written first, checked second; leave marks first, unlinks second: whichever order the two
    # interleave in, a beat of a left view ends without its file
    if view is not None and storage.cache_path(_left(view), folder).exists():
        written.unlink(missing_ok=True)


def leave(storage: Storage, *, scan_id: int, user_id: int, view: str | None = None) -> None:
    """``user`` closed the scan (in ``view``: its later heartbeats are refused)."""
    folder = _folder(scan_id)
    if view is not None:
        storage.put_cache(_left(view), b"", folder=folder)
        cutoff = time.time() - LEFT_KEEP_S
        for old in (storage.cache_dir / folder).glob(_left("*")):
            try:
                if old.stat().st_mtime < cutoff:
                    old.unlink()
            except FileNotFoundError:  # another leave pruned it meanwhile
                pass
    storage.cache_path(f"{user_id}.json", folder).unlink(missing_ok=True)


def present(storage: Storage, *, scan_id: int, now: float | None = None) -> list[Present]:
    """Everyone whose heartbeat for the scan is younger than ``STALE_S``, painting first."""
    now = time.time() if now is None else now
    out = []
    for path in (storage.cache_dir / _folder(scan_id)).glob("*.json"):
        try:
            body = json.loads(path.read_text())
        except (OSError, ValueError):  # removed or being replaced meanwhile
            continue
        age = now - float(body.get("at", 0))
        if 0 <= age <= STALE_S:
            who = int(body["user_id"]), str(body["user"])
            out.append(Present(*who, painting=bool(body["painting"]), seen_s=age))
    return sorted(out, key=lambda p: (not p.painting, p.user))
