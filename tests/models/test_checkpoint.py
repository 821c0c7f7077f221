"""Self-describing checkpoints: round trip, contents, atomic writes, bad files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from models.checkpoint import checkpoint_files, load_checkpoint, read_checkpoint
from models.infer import member_logits, resolve_device
from models.tiling import TileParams
from models.train import TrainParams, train_member
from spherelabel.errors import ConfigError
from spherelabel.schemas import ClassSchema

from .conftest import toy_scan

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, schema: ClassSchema) -> tuple[Path, object]:
    path = tmp_path_factory.mktemp("ckpt") / "unet_tiny.pt"
    params = TrainParams(
        epochs=2, batch_size=3, tiles=TileParams(n_tiles=3, buffer=16), device="cpu"
    )
    result = train_member(
        "unet_tiny",
        [toy_scan("a", 0)],
        [toy_scan("c", 2)],
        schema=schema,
        stack="IRZ_N3_CAP",
        params=params,
        out=path,
    )
    return path, result


def test_reloaded_member_gives_the_same_outputs(trained: tuple[Path, object]) -> None:
    path, result = trained
    sample = toy_scan("x", 7)
    loaded = load_checkpoint(path)
    outs = []
    for model, meta in ((result.model, result.meta), (loaded.model, loaded.meta)):  # type: ignore[attr-defined]
        image = meta.inputs.normalise(sample.select(meta.inputs.channels), sample.void)
        outs.append(member_logits(model.eval(), image, meta.tiles, device=CPU))
    assert torch.equal(outs[0], outs[1])


def test_checkpoint_describes_itself(trained: tuple[Path, object], schema: ClassSchema) -> None:
    path, _ = trained
    _, meta = read_checkpoint(path)
    assert meta.member.name == "unet_tiny" and meta.member.in_channels == 9
    assert meta.member.fusion == "multi" and meta.member.groups == 3
    assert meta.inputs.stack == "IRZ_N3_CAP" and len(meta.inputs.mean) == 9
    assert meta.class_schema == schema
    assert meta.tiles.n_tiles == 3 and meta.grid["step_v_deg"] == 1.0
    assert [s.name for s in meta.trained_on] == ["a"] and len(
        meta.trained_on[0].label_version
    ) == 16
    assert meta.metrics["best_epoch"] in (1, 2) and "miou_no_void" in meta.metrics["val"]
    assert meta.software["torch"] == torch.__version__
    raw = torch.load(path, weights_only=True)
    assert json.loads(raw["meta"])["format"] == "spherelabel-member/1"
    assert not list(path.parent.glob(".*tmp"))  # the temporary file was renamed away
    assert checkpoint_files(path.parent) == [path]


def test_bad_checkpoints_are_config_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="not a readable checkpoint"):
        load_checkpoint(bad)
    torch.save({"weights": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ConfigError, match="not a SphereLabel member"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(ConfigError, match="no member checkpoint"):
        checkpoint_files(tmp_path / "empty")


def test_cuda_request_without_gpu_is_a_config_error() -> None:
    if torch.cuda.is_available():
        pytest.skip("a GPU is present")
    with pytest.raises(ConfigError, match="CUDA"):
        resolve_device("cuda")
    assert resolve_device("auto") == CPU
