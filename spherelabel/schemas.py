"""Class schemas: ids, names, colours, validated from TOML/YAML files.

Built-in schemas live in ``spherelabel/configs/schemas``; a user schema is any file of the same
shape (TOML, YAML or JSON). Id ``0`` is Void (a pixel with no return) by convention; ``255``
(``UNLABELLED``) means "not labelled yet" and is never a class. ``source_map`` translates the ids
of files that do not use the schema's ids (a dataset's own ids, LAS classification codes, a
lab's own numbering) into the schema's ids on read; ``--label-map FILE`` (``load_label_map``)
does the same from a small TOML or CSV table and wins over the schema's.
"""

from __future__ import annotations

import csv
import io
import json
import re
import tomllib
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from .errors import ConfigError, LabelError
from .scan import UNLABELLED

DEFAULT_SCHEMA = "mangrove3d"
_COLOR = re.compile(r"^#[0-9a-fA-F]{6}$")


class ClassDef(BaseModel):
    id: int = Field(ge=0, le=254)
    name: str = Field(min_length=1)
    color: str

    @field_validator("color")
    @classmethod
    def _hex(cls, value: str) -> str:
        if not _COLOR.match(value):
            raise ValueError(f"colour {value!r} is not #rrggbb")
        return value.lower()

    @property
    def rgb(self) -> tuple[int, int, int]:
        return (int(self.color[1:3], 16), int(self.color[3:5], 16), int(self.color[5:7], 16))


class ClassSchema(BaseModel):
    name: str = Field(min_length=1)
    description: str = ""
    void: int | None = 0
    classes: list[ClassDef] = Field(min_length=2)
    source_map: dict[int, int] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self) -> ClassSchema:
        ids = [c.id for c in self.classes]
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate class ids in {ids}")
        if sorted(ids) != list(range(len(ids))):
            raise ValueError(f"class ids must be 0..{len(ids) - 1} without gaps, got {sorted(ids)}")
        if self.void is not None and self.void not in ids:
            raise ValueError(f"void id {self.void} is not a class")
        bad = {k: v for k, v in self.source_map.items() if v != UNLABELLED and v not in ids}
        if bad:
            raise ValueError(f"source_map targets unknown ids: {bad}")
        return self

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    @property
    def names(self) -> list[str]:
        return [c.name for c in sorted(self.classes, key=lambda c: c.id)]

    def palette(self) -> np.ndarray:
        """(256, 3) uint8 colour table; unknown ids (255 included) are mid grey."""
        table = np.full((256, 3), 128, dtype=np.uint8)
        for c in self.classes:
            table[c.id] = c.rgb
        return table

    def check_labels(self, labels: np.ndarray, *, path: str | Path | None = None) -> None:
        """Raise LabelError if ``labels`` ((N,) int) holds an id that is neither a class nor 255."""
        values, counts = np.unique(np.asarray(labels), return_counts=True)
        self.check_counts(values, counts, path=path)

    def check_counts(
        self, values: np.ndarray, counts: np.ndarray, *, path: str | Path | None = None
    ) -> None:
        """``check_labels`` on distinct ids ``values`` held by ``counts`` points each."""
        bad = (values != UNLABELLED) & ((values < 0) | (values >= self.num_classes))
        if bad.any():
            raise unknown_ids_error(
                values[bad], counts[bad], f"schema {self.name!r} (ids 0..{self.num_classes - 1}, "
                "255 = not labelled)", path=path,
            )  # fmt: skip

    def class_id(self, name: str) -> int | None:
        """The id of the class named ``name`` (case-insensitive), or None."""
        low = name.strip().lower()
        return next((c.id for c in self.classes if c.name.lower() == low), None)

    def map_source(self, raw: np.ndarray) -> np.ndarray:
        """Translate a dataset's raw ids ((N,) int) to schema ids ((N,) uint8); unmapped -> 255.

        Without a ``source_map`` the ids are taken as they are (and checked).
        """
        if not self.source_map:
            out = raw.astype(np.int64)
            self.check_labels(out)
            return out.astype(np.uint8)
        lut_size = max(int(raw.max(initial=0)), max(self.source_map)) + 1
        lut = np.full(lut_size, UNLABELLED, dtype=np.uint8)
        for src, dst in self.source_map.items():
            lut[src] = dst
        raw = raw.astype(np.int64)
        if raw.size and raw.min() < 0:
            raise LabelError(f"negative label ids in {self.name!r} source data")
        return lut[raw]


def unknown_ids_error(
    ids: np.ndarray, counts: np.ndarray, target: str, *, path: str | Path | None = None
) -> LabelError:
    """The one-line LabelError for label ids (distinct, sorted) that ``target`` lacks."""
    shown = [int(v) for v in ids[:8]]
    listed = str(shown) if len(ids) <= 8 else str(shown)[:-1] + ", …]"
    total = int(np.sum(counts))
    return LabelError(
        f"label ids {listed} are not in {target}; {total:,} point{'s' * (total != 1)} hold them",
        path=path,
        hint="map them with --label-map FILE or the schema's source_map, 255 = not labelled; "
        "or choose another --schema",
    )


def apply_label_map(
    raw: np.ndarray, mapping: dict[int, int], *, what: str, path: str | Path | None = None
) -> np.ndarray:
    """(N,) uint8 schema ids of a file's own (N,) integer ids through ``mapping``.

    Every id present must be mapped (an id mapped to 255 becomes "not labelled"); otherwise one
    LabelError names the first unmapped ids and how many points hold them.
    """
    ids = np.asarray(raw).astype(np.int64)
    if ids.size == 0:
        return np.zeros(0, dtype=np.uint8)
    if ids.min() < 0:
        raise LabelError("negative label ids in the file", path=path)
    top = max(int(ids.max()), max(mapping, default=0))
    lut = np.full(top + 1, -1, dtype=np.int64)
    for src, dst in mapping.items():
        lut[src] = dst
    mapped = lut[ids]
    missing = mapped < 0
    if missing.any():
        values, counts = np.unique(ids[missing], return_counts=True)
        raise unknown_ids_error(values, counts, what, path=path)
    return mapped.astype(np.uint8)


def load_label_map(path: str | Path, schema: ClassSchema | None = None) -> dict[int, int]:
    """{file id: schema id} from a TOML table (``1000 = 1`` or ``1000 = "ground"``, at the top
    or under ``[map]``) or a CSV of ``source,target`` rows (a header row is skipped).

    Targets are schema ids (0..254, 255 = not labelled) or class names of ``schema``.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError("no such label-map file", path=path)
    text = path.read_text(encoding="utf-8")
    pairs: list[tuple[str, object]]
    if path.suffix.lower() == ".csv":
        rows = [r for r in csv.reader(io.StringIO(text)) if r and not r[0].startswith("#")]
        if rows and not rows[0][0].strip().lstrip("-").isdigit():
            rows = rows[1:]  # header
        if any(len(r) != 2 for r in rows):
            raise ConfigError("a label-map CSV row is 'source,target'", path=path)
        pairs = [(r[0].strip(), r[1].strip()) for r in rows]
    else:
        try:
            table = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"cannot parse label map: {exc}", path=path) from None
        table = table.get("map", table) if isinstance(table.get("map"), dict) else table
        pairs = list(table.items())
    out: dict[int, int] = {}
    for key, value in pairs:
        src = _label_id(key, None, path=path, what="source id", limit=None)
        out[src] = _label_id(value, schema, path=path, what=f"target of {src}", limit=UNLABELLED)
    if not out:
        raise ConfigError("the label map is empty", path=path)
    return out


def _label_id(
    value: object, schema: ClassSchema | None, *, path: Path, what: str, limit: int | None
) -> int:
    text = str(value).strip()
    if text.lstrip("-").isdigit() and not isinstance(value, bool):
        number = int(text)
        if number < 0 or (limit is not None and number > limit):
            bound = "0.." + (str(limit) if limit is not None else "")
            raise ConfigError(f"label map {what} {number} is outside {bound}", path=path)
        outside = schema is not None and number != UNLABELLED and number >= schema.num_classes
        if limit is not None and schema is not None and outside:
            raise ConfigError(
                f"label map {what} {number} is not a class of schema {schema.name!r}", path=path
            )
        return number
    if limit is not None and schema is not None and (found := schema.class_id(text)) is not None:
        return found
    raise ConfigError(
        f"label map {what} {text!r} is not an id"
        + ("" if limit is None or schema is None else f" or a class of {schema.name!r}"),
        path=path,
    )


def schema_from_manifest(manifest: dict[str, object]) -> ClassSchema | None:
    """The class schema a projected folder's manifest stores in full (``class_schema``), else
    the one its source names (built-in or a path), else None."""
    stored = manifest.get("class_schema")
    if isinstance(stored, dict):
        try:
            return ClassSchema.model_validate(stored)
        except ValidationError as exc:
            raise ConfigError(
                f"the stored class schema is invalid: {exc.errors()[0]['msg']}"
            ) from None
    source = manifest.get("source")
    name = source.get("schema") if isinstance(source, dict) else None
    return load_schema(str(name)) if name else None


def scans_schema(manifests: list[dict[str, object]], given: str | None = None) -> ClassSchema:
    """The one class schema of projected scans: ``given`` (``--schema``) if set, else the one
    their folders store (``schema_from_manifest``), else DEFAULT_SCHEMA; ConfigError when the
    scans use several."""
    if given:
        return load_schema(given)
    found: dict[str, ClassSchema] = {}
    for manifest in manifests:
        schema = schema_from_manifest(manifest)
        if schema is not None:
            found.setdefault(schema.name, schema)
    if len(found) > 1:
        raise ConfigError(f"the scans use several class schemas {sorted(found)}", hint="--schema")
    return next(iter(found.values())) if found else load_schema(DEFAULT_SCHEMA)


def builtin_schema_names() -> list[str]:
    folder = resources.files("spherelabel") / "configs" / "schemas"
    return sorted(
        p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml")
    )


def _parse(text: str, suffix: str, origin: str) -> ClassSchema:
    try:
        if suffix == ".json":
            raw = json.loads(text)
        elif suffix in {".yaml", ".yml"}:
            raw = yaml.safe_load(text)
        else:
            raw = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, yaml.YAMLError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot parse class schema: {exc}", path=origin) from exc
    if not isinstance(raw, dict):
        raise ConfigError("class schema must be a table/mapping", path=origin)
    try:
        return ClassSchema.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ConfigError(
            f"invalid class schema at {where or 'top'}: {first['msg']}", path=origin
        ) from exc


@lru_cache(maxsize=32)
def _builtin(name: str) -> ClassSchema:
    res = resources.files("spherelabel") / "configs" / "schemas" / f"{name}.toml"
    return _parse(res.read_text(encoding="utf-8"), ".toml", f"<builtin {name}>")


def load_schema(name_or_path: str | Path = DEFAULT_SCHEMA) -> ClassSchema:
    """A built-in schema by name (``mangrove3d``…) or a user schema from a .toml/.yaml file."""
    text = str(name_or_path)
    if text in builtin_schema_names():
        return _builtin(text)
    path = Path(text)
    if not path.is_file():
        raise ConfigError(
            f"no class schema named {text!r}",
            hint=f"use one of {', '.join(builtin_schema_names())} or a .toml/.yaml/.json file",
        )
    return _parse(path.read_text(encoding="utf-8"), path.suffix.lower(), str(path))
