"""The annotation-effort log: pixels painted and active time, per scan and per annotator.

Input is an export of the server's ``annotation_events`` table, one event per saved edit:

- JSON: a list of objects, or ``{"events": [...]}``;
- CSV: a header row and one event per line.

Fields (other fields are ignored): ``pixels_changed`` and ``active_seconds`` (required); the scan
as ``scan`` / ``scan_name`` / ``scan_id``; the annotator as ``user`` / ``username`` /
``annotator`` / ``user_id`` (missing: ``unknown``); ``tool`` and ``created_at`` (optional).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError

SCAN_KEYS = ("scan", "scan_name", "scan_id")
USER_KEYS = ("user", "username", "annotator", "user_id")


@dataclass(frozen=True)
class EffortEvent:
    scan: str
    user: str
    pixels: int
    seconds: float
    tool: str = ""
    created_at: str = ""


def _first(row: Mapping[str, Any], keys: Sequence[str], default: str | None = None) -> str:
    for key in keys:
        value = row.get(key)
        if value not in (None, ""):
            return str(value)
    if default is None:
        raise KeyError(keys[0])
    return default


def parse_event(row: Mapping[str, Any]) -> EffortEvent:
    """One event from a mapping (see the module docstring); KeyError/ValueError when malformed."""
    return EffortEvent(
        scan=_first(row, SCAN_KEYS),
        user=_first(row, USER_KEYS, "unknown"),
        pixels=int(float(row["pixels_changed"])),
        seconds=float(row["active_seconds"]),
        tool=str(row.get("tool") or ""),
        created_at=str(row.get("created_at") or ""),
    )


def read_events(path: str | Path) -> list[EffortEvent]:
    """Events of a JSON or CSV export; a malformed file or row is a ConfigError naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read the events file: {exc.strerror}", path=path) from exc
    rows: list[Mapping[str, Any]]
    if path.suffix.lower() == ".csv":
        rows = list(csv.DictReader(text.splitlines()))
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"events file is not JSON: {exc}", path=path) from exc
        data = data.get("events", data) if isinstance(data, dict) else data
        if not isinstance(data, list) or not all(isinstance(r, dict) for r in data):
            raise ConfigError("events JSON must be a list of objects", path=path)
        rows = data
    events = []
    for i, row in enumerate(rows):
        try:
            events.append(parse_event(row))
        except (KeyError, ValueError, TypeError) as exc:
            raise ConfigError(
                f"event {i + 1} is malformed ({exc})",
                path=path,
                hint="each event needs a scan, pixels_changed and active_seconds",
            ) from None
    return events


def summarise(events: Sequence[EffortEvent], by: str) -> list[dict[str, Any]]:
    """Totals per ``scan`` or ``user``: events, pixels, active seconds, pixels per active minute;
    sorted by key."""
    if by not in ("scan", "user"):
        raise ValueError(f"summarise by scan or user, not {by!r}")
    groups: dict[str, list[EffortEvent]] = {}
    for e in events:
        groups.setdefault(getattr(e, by), []).append(e)
    out = []
    for key in sorted(groups):
        group = groups[key]
        pixels = sum(e.pixels for e in group)
        seconds = sum(e.seconds for e in group)
        out.append(
            {
                by: key,
                "events": len(group),
                "pixels": pixels,
                "active_s": seconds,
                "pixels_per_min": pixels / (seconds / 60) if seconds > 0 else None,
            }
        )
    return out
