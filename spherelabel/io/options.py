"""What the registry passes to a format's reader and writer."""

from __future__ import annotations

from dataclasses import dataclass

from ..schemas import ClassSchema

LABELS_NONE = "none"
"""``ReadOptions.labels`` value that reads no labels at all."""


@dataclass(frozen=True)
class ReadOptions:
    """schema: the class schema labels refer to (None: ids taken as they are, 0..255 checked);
    columns: role -> column index or header name, for delimited text only;
    label_map: the file's own id -> schema id (``--label-map``), wins over the schema's
    ``source_map``; labels: which property/dimension holds the labels (``classification``,
    ``label``, any field name; ``"none"`` reads none; None: the format's usual names)."""

    schema: ClassSchema | None = None
    columns: dict[str, int | str] | None = None
    label_map: dict[int, int] | None = None
    labels: str | None = None


@dataclass(frozen=True)
class WriteOptions:
    """schema: checks label ids and gives class colours; compress: LAZ instead of LAS."""

    schema: ClassSchema | None = None
    compress: bool = False
