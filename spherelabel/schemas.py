"""Class schemas: ids, names, colours, validated from TOML/YAML files.

Built-in schemas live in ``spherelabel/configs/schemas``; a user schema is any file of the same
shape. Id ``0`` is Void (a pixel with no return) by convention; ``255`` (``UNLABELLED``) means
"not labelled yet" and is never a class. ``source_map`` translates ids of a dataset's own files
(Semantic3D, SemanticKITTI) into the schema's ids.
"""

from __future__ import annotations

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
        values = np.unique(labels)
        bad = values[(values != UNLABELLED) & ((values < 0) | (values >= self.num_classes))]
        if bad.size:
            raise LabelError(
                f"label ids {bad[:10].tolist()} are not in schema {self.name!r} "
                f"(ids 0..{self.num_classes - 1}, 255 = unlabelled)",
                path=path,
                hint="map them with the schema's source_map or choose another schema",
            )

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


def builtin_schema_names() -> list[str]:
    folder = resources.files("spherelabel") / "configs" / "schemas"
    return sorted(
        p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml")
    )


def _parse(text: str, suffix: str, origin: str) -> ClassSchema:
    try:
        raw = yaml.safe_load(text) if suffix in {".yaml", ".yml"} else tomllib.loads(text)
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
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
            hint=f"use one of {', '.join(builtin_schema_names())} or a .toml/.yaml file",
        )
    return _parse(path.read_text(encoding="utf-8"), path.suffix.lower(), str(path))
