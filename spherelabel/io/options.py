"""What the registry passes to a format's reader and writer."""

from __future__ import annotations

from dataclasses import dataclass

from ..schemas import ClassSchema


@dataclass(frozen=True)
class ReadOptions:
    """schema: the class schema labels refer to (None: ids taken as they are, 0..255 checked);
    columns: role -> column index or header name, for delimited text only."""

    schema: ClassSchema | None = None
    columns: dict[str, int | str] | None = None


@dataclass(frozen=True)
class WriteOptions:
    """schema: checks label ids and gives class colours; compress: LAZ instead of LAS."""

    schema: ClassSchema | None = None
    compress: bool = False
