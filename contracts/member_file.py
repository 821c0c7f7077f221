"""Member checkpoint files read without torch: their metadata and the table of their tensors.

A member checkpoint (``models.checkpoint``) is ``torch.save({"state_dict": ..., "meta": json})``:
a zip archive whose ``<name>/data.pkl`` pickles the dict and whose ``<name>/data/<key>`` entries
hold the tensors' raw storages. The server runs no torch, yet checks an uploaded checkpoint before
it stores it, so this reads the pickle with an unpickler that knows only the names torch's own
``weights_only`` loader allows in a dict of plain tensors (``torch._utils._rebuild_tensor_v2``,
the typed storages, ``collections.OrderedDict``) and builds none of them: a tensor becomes a
``TensorEntry`` (storage type, shape, storage key), checked against the bytes the archive holds.
Any other name in the pickle is refused, so no pickled code runs. ``MemberMeta`` is the part of
the metadata the server checks against a project; ``models.checkpoint.CheckpointMeta`` is the
whole of it (tests/contracts/test_member_file.py keeps the two in step).
"""

from __future__ import annotations

import collections
import json
import math
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from spherelabel.errors import ConfigError

from .members import MemberName

FORMAT: Literal["spherelabel-member/1"] = "spherelabel-member/1"
MAX_PICKLE_BYTES = 64 * 2**20
"""The pickle holds the metadata and a few records per tensor, never the weights themselves."""
STORAGE_BYTES = {
    "DoubleStorage": 8, "FloatStorage": 4, "HalfStorage": 2, "BFloat16Storage": 2,
    "LongStorage": 8, "IntStorage": 4, "ShortStorage": 2, "CharStorage": 1, "ByteStorage": 1,
    "BoolStorage": 1,
}  # fmt: skip
"""Bytes per element of the storage types a checkpoint may hold."""


@dataclass(frozen=True)
class TensorEntry:
    """One tensor of the state dict as the pickle describes it.

    Attributes:
        storage: the storage type (``HalfStorage``, ``FloatStorage``, ...; ``STORAGE_BYTES``).
        shape: the tensor's shape (``()`` for a scalar).
        key: its storage's entry under ``data/`` in the archive.
    """

    storage: str
    shape: tuple[int, ...]
    key: str

    @property
    def numel(self) -> int:
        return math.prod(self.shape)


class MemberSpec(BaseModel):
    """``models.members.MemberConfig`` as stored: what rebuilds the network."""

    model_config = ConfigDict(extra="forbid")

    name: MemberName
    in_channels: int = Field(ge=1)
    num_classes: int = Field(ge=2)
    fusion: Literal["multi", "early"]

    @model_validator(mode="after")
    def _groups(self) -> MemberSpec:
        if self.fusion == "multi" and self.in_channels % 3:
            raise ValueError(f"multi-encoder fusion needs 3×N channels, got {self.in_channels}")
        return self


class InputsSpec(BaseModel):
    """``models.inputs.InputSpec`` as stored: the stack and its channels (and normalisation)."""

    model_config = ConfigDict(extra="allow")

    stack: str
    channels: list[str] = Field(min_length=1)


class TilesSpec(BaseModel):
    """``models.tiling.TileParams`` as stored."""

    model_config = ConfigDict(extra="forbid")

    n_tiles: int = Field(ge=1)
    buffer: int = Field(ge=0)
    multiple: int = Field(ge=1)


class MemberMeta(BaseModel):
    """The metadata of a member checkpoint, as far as the server checks and records it."""

    model_config = ConfigDict(extra="allow")

    format: Literal["spherelabel-member/1"]
    member: MemberSpec
    inputs: InputsSpec
    class_schema: dict[str, Any]
    grid: dict[str, Any]
    tiles: TilesSpec
    metrics: dict[str, Any] = Field(default_factory=dict)
    train: dict[str, Any] = Field(default_factory=dict)
    encoder_init: str = "random"


@dataclass(frozen=True)
class MemberFile:
    """A member checkpoint as read without torch: its metadata and its tensors by name."""

    meta: MemberMeta
    tensors: dict[str, TensorEntry]

    @property
    def parameters(self) -> int:
        return sum(t.numel for t in self.tensors.values())


@dataclass(frozen=True)
class _StorageType:
    name: str


@dataclass(frozen=True)
class _StorageRef:
    storage: str
    key: str
    numel: int


def _rebuild_tensor(storage: Any, offset: Any, size: Any, stride: Any, *rest: Any) -> TensorEntry:
    """Stands in for ``torch._utils._rebuild_tensor_v2``: describes the tensor, builds nothing."""
    if not isinstance(storage, _StorageRef) or not isinstance(size, tuple):
        raise pickle.UnpicklingError("a tensor record of an unknown form")
    if not all(isinstance(n, int) and n >= 0 for n in (offset, *size, *stride)):
        raise pickle.UnpicklingError("a tensor record with a bad shape")
    extent = offset + sum((n - 1) * s for n, s in zip(size, stride, strict=True)) + 1
    if all(size) and extent > storage.numel:
        raise pickle.UnpicklingError(f"a tensor of shape {size} runs past its storage")
    return TensorEntry(storage=storage.storage, shape=tuple(size), key=storage.key)


class _Unpickler(pickle.Unpickler):
    """Resolves only the names of a pickled dict of tensors (the module docstring)."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return _rebuild_tensor
        if module == "torch" and name in STORAGE_BYTES:
            return _StorageType(name)
        raise pickle.UnpicklingError(f"{module}.{name} has no place in a member checkpoint")

    def persistent_load(self, pid: Any) -> _StorageRef:
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"):
            raise pickle.UnpicklingError("a storage record of an unknown form")
        _, kind, key, _location, numel = pid
        if not isinstance(kind, _StorageType) or not isinstance(numel, int) or numel < 0:
            raise pickle.UnpicklingError("a storage record of an unknown form")
        return _StorageRef(storage=kind.name, key=str(key), numel=numel)


def read_member_file(src: str | Path | IO[bytes], *, name: str = "") -> MemberFile:
    """The metadata and tensor table of a member checkpoint (a path or a seekable binary file).

    ``name`` names the file in errors (an upload's file name). Raises ConfigError, one line,
    when the file is no SphereLabel member checkpoint: not a torch archive, a pickle naming
    anything but tensors, a storage missing or short, metadata missing or invalid.
    """
    shown = name or (str(src) if isinstance(src, str | Path) else "the file")

    def refuse(problem: str) -> ConfigError:
        return ConfigError(f"{shown}: {problem}")

    try:
        with zipfile.ZipFile(src) as archive:
            raw, sizes, prefix = _unpickle(archive)
    except ConfigError as exc:
        raise refuse(exc.problem) from None
    except Exception as exc:  # zipfile and pickle raise many types for foreign or broken data
        problem = "no torch.save zip archive" if isinstance(exc, zipfile.BadZipFile) else exc
        raise refuse(f"not a SphereLabel member checkpoint ({problem})") from None
    if not isinstance(raw, dict) or set(raw) != {"state_dict", "meta"}:
        raise refuse("not a SphereLabel member checkpoint (no state_dict and meta)")
    state, text = raw["state_dict"], raw["meta"]
    if not isinstance(state, dict) or not state or not isinstance(text, str):
        raise refuse("not a SphereLabel member checkpoint (no state_dict and meta)")
    tensors: dict[str, TensorEntry] = {}
    for key, entry in state.items():
        if not isinstance(key, str) or not isinstance(entry, TensorEntry):
            raise refuse(f"state_dict entry {key!r} is not a tensor")
        stored = sizes.get(f"{prefix}data/{entry.key}")
        if stored is None or stored < entry.numel * STORAGE_BYTES[entry.storage]:
            raise refuse(f"the weights of {key} are missing or cut short")
        tensors[key] = entry
    try:
        meta = MemberMeta.model_validate(json.loads(text))
    except json.JSONDecodeError:
        raise refuse("its metadata is not JSON") from None
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise refuse(f"metadata {where}: {first['msg']}") from None
    return MemberFile(meta=meta, tensors=tensors)


def _unpickle(archive: zipfile.ZipFile) -> tuple[Any, dict[str, int], str]:
    """(the unpickled ``data.pkl``, the archive's entry sizes, the entries' common prefix)."""
    sizes = {i.filename: i.file_size for i in archive.infolist()}
    pickles = [n for n in sizes if n.count("/") == 1 and n.endswith("/data.pkl")]
    if len(pickles) != 1:
        raise ConfigError("not a SphereLabel member checkpoint (no data.pkl in the archive)")
    prefix = pickles[0].removesuffix("data.pkl")
    if sizes[pickles[0]] > MAX_PICKLE_BYTES:
        raise ConfigError("not a SphereLabel member checkpoint (its pickle is too large)")
    order = f"{prefix}byteorder"  # absent in archives of older torch: little-endian
    if order in sizes and archive.read(order).strip() != b"little":
        raise ConfigError("the checkpoint was written on a big-endian machine")
    with archive.open(pickles[0]) as fh:
        return _Unpickler(fh).load(), sizes, prefix
