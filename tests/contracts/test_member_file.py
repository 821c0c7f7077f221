"""Member checkpoints read without torch (``contracts.member_file``) agree with the torch loader
(``models.checkpoint``), float16 files included; anything but a dict of tensors is refused
without running it."""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import pytest
import torch

from contracts.member_file import STORAGE_BYTES, read_member_file
from models.checkpoint import load_checkpoint, read_checkpoint
from spherelabel.errors import ConfigError
from tests.conftest import member_checkpoint


@pytest.mark.parametrize("half", [False, True])
def test_reads_what_the_torch_loader_reads(tmp_path: Path, half: bool) -> None:
    full = member_checkpoint(tmp_path / "full.pt")
    path = member_checkpoint(tmp_path / "m.pt", half=half)
    model = load_checkpoint(full).model
    found = read_member_file(path)
    state, meta = read_checkpoint(path)
    assert found.meta.member.model_dump() == meta.member.model_dump()
    assert found.meta.inputs.stack == meta.inputs.stack == "IRZ"
    assert found.meta.inputs.channels == meta.inputs.channels
    assert found.meta.tiles.model_dump() == meta.tiles.model_dump()
    assert found.meta.class_schema == meta.class_schema.model_dump(mode="json")
    assert found.meta.metrics["val"]["miou_no_void"] == 0.5 and found.meta.train["seed"] == 0
    assert {k: t.shape for k, t in found.tensors.items()} == {
        k: tuple(v.shape) for k, v in state.items()
    }
    assert found.parameters == sum(v.numel() for v in state.values())
    params = {name for name, _ in model.named_parameters()}
    kinds = {found.tensors[k].storage for k in params}
    assert kinds == {"HalfStorage" if half else "FloatStorage"}
    # buffers keep their type: batch-norm statistics stay float32, their counters int64
    buffers = {found.tensors[k].storage for k in found.tensors if k not in params}
    assert buffers == {"FloatStorage", "LongStorage"}
    # the torch loader casts float16 back: float32 tensors, the model runs as before
    assert {v.dtype for v in state.values()} <= {torch.float32, torch.int64}
    x = torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        before, after = model(x), load_checkpoint(path).model(x)
    assert torch.allclose(before, after, atol=0.05 if half else 0.0)


def test_float16_files_are_half_the_size(tmp_path: Path) -> None:
    full = member_checkpoint(tmp_path / "full.pt")
    half = member_checkpoint(tmp_path / "half.pt", half=True)
    assert 0.45 < half.stat().st_size / full.stat().st_size < 0.6


class _Payload:
    """Unpickling this would create ``marker`` (a reduce to a function of the standard library)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (os.rename, (str(self.marker.with_suffix(".src")), str(self.marker)))


def test_a_pickle_naming_anything_but_tensors_is_refused_unrun(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    marker.with_suffix(".src").write_text("x")
    evil = tmp_path / "evil.pt"
    torch.save({"state_dict": {"w": _Payload(marker)}, "meta": "{}"}, evil)
    with pytest.raises(ConfigError, match="posix.rename has no place in a member checkpoint"):
        read_member_file(evil, name="evil.pt")
    assert not marker.exists()


def test_files_that_are_no_member_checkpoint(tmp_path: Path) -> None:
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(ConfigError, match="junk.pt: not a SphereLabel member checkpoint"):
        read_member_file(junk, name="junk.pt")
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)  # a torch file, not a member's
    with pytest.raises(ConfigError, match="no state_dict and meta"):
        read_member_file(other)
    bad_meta = tmp_path / "bad_meta.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}, "meta": '{"format": "x"}'}, bad_meta)
    with pytest.raises(ConfigError, match="metadata format"):
        read_member_file(bad_meta)


def test_weights_cut_short_are_refused(tmp_path: Path) -> None:
    path = member_checkpoint(tmp_path / "m.pt", half=True)
    short = io.BytesIO()
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(short, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            dst.writestr(info, data[: len(data) // 2] if "/data/" in info.filename else data)
    short.seek(0)
    with pytest.raises(ConfigError, match="missing or cut short"):
        read_member_file(short, name="short.pt")
    assert STORAGE_BYTES["HalfStorage"] == torch.tensor([], dtype=torch.float16).element_size()
