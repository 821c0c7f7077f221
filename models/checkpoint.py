"""Self-describing member checkpoints: weights plus everything needed to use them.

One file per member: ``torch.save({"state_dict": ..., "meta": "<json>"})``. The JSON holds the
member name and build options, the stack recipe and normalisation, the full class schema, the
grid, the tiling, the scans and label versions it was trained on and its metrics, so
``load_checkpoint`` needs no other config. Files are written to a temporary name and renamed
(never half-written) and read with ``torch.load(weights_only=True)``: no pickled code runs.
Weights may be stored as float16 (``half``: half the size, for checkpoints shipped in the
repository); reading casts every floating-point tensor back to float32. The server, which runs no
torch, reads the same files with ``contracts.member_file``.
"""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from torch import nn

from contracts.member_file import FORMAT
from spherelabel.errors import ConfigError
from spherelabel.schemas import ClassSchema

from .inputs import InputSpec
from .members import MemberConfig, build_member
from .tiling import TileParams

SUFFIX = ".pt"


class TrainedScan(BaseModel):
    """A scan a member learnt from and the version of its labels."""

    name: str
    label_version: str = ""


class CheckpointMeta(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: Literal["spherelabel-member/1"] = FORMAT
    member: MemberConfig
    inputs: InputSpec
    class_schema: ClassSchema
    grid: dict[str, Any] = Field(default_factory=dict)
    tiles: TileParams = TileParams()
    trained_on: list[TrainedScan] = Field(default_factory=list)
    metrics: dict[str, Any] = Field(default_factory=dict)
    train: dict[str, Any] = Field(default_factory=dict)
    encoder_init: str = "random"
    software: dict[str, str] = Field(default_factory=dict)
    created: str = Field(default_factory=lambda: datetime.now(UTC).isoformat(timespec="seconds"))

    def to_json(self) -> str:
        return self.model_dump_json(indent=1)


def software_versions() -> dict[str, str]:
    import segmentation_models_pytorch as smp

    return {"torch": torch.__version__, "smp": smp.__version__, "spherelabel": "0.1.0"}


def save_checkpoint(
    path: str | Path, model: nn.Module, meta: CheckpointMeta, *, half: bool = False
) -> Path:
    """Write ``model``'s weights and ``meta`` to ``path`` atomically (temporary file + rename).

    half: store the parameters as float16; buffers (batch-norm statistics, whose small variances
    float16 would round coarsely) stay as they are.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    params = {name for name, _ in model.named_parameters()}
    state = {
        k: v.detach().cpu().half() if half and k in params and v.is_floating_point()
        else v.detach().cpu()
        for k, v in model.state_dict().items()
    }  # fmt: skip
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save({"state_dict": state, "meta": meta.to_json()}, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], CheckpointMeta]:
    """The state dict (floating-point tensors as float32, whatever was stored) and validated
    meta of a checkpoint file (ConfigError if it is not one)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("checkpoint file not found", path=path)
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for truncated or foreign files
        raise ConfigError(f"not a readable checkpoint: {exc}", path=path) from exc
    if not isinstance(raw, dict) or "state_dict" not in raw or "meta" not in raw:
        raise ConfigError("not a SphereLabel member checkpoint", path=path)
    try:
        meta = CheckpointMeta.model_validate(json.loads(raw["meta"]))
    except (ValidationError, json.JSONDecodeError) as exc:
        raise ConfigError(f"checkpoint metadata is invalid: {exc}", path=path) from exc
    state = {k: v.float() if v.is_floating_point() else v for k, v in raw["state_dict"].items()}
    return state, meta


def load_checkpoint(path: str | Path, *, device: str | torch.device = "cpu") -> LoadedMember:
    """Rebuild the member from a checkpoint (random init is overwritten; nothing is downloaded)."""
    state, meta = read_checkpoint(path)
    model = build_member(meta.member)
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise ConfigError(
            f"weights do not fit member {meta.member.name}: {exc}", path=path
        ) from exc
    model.to(device).eval()
    return LoadedMember(model=model, meta=meta, path=Path(path))


class LoadedMember:
    """A member ready for inference: the network (eval mode) and its metadata."""

    def __init__(self, model: nn.Module, meta: CheckpointMeta, path: Path | None = None) -> None:
        self.model = model
        self.meta = meta
        self.path = path

    @property
    def name(self) -> str:
        return self.meta.member.name


def checkpoint_files(model_dir: str | Path) -> list[Path]:
    """A checkpoint file itself, or the member checkpoints (``*.pt``) of a model folder, sorted."""
    path = Path(model_dir)
    if path.is_file():
        return [path]
    files = sorted(path.glob(f"*{SUFFIX}")) if path.is_dir() else []
    if not files:
        raise ConfigError(
            "no member checkpoint (*.pt) found",
            path=path,
            hint="pass the --out folder of `spherelabel train`",
        )
    return files
