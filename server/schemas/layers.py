"""Layers: the maps of a scan the browser can show (PNG) or a script can read (.npy)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

LayerKind = Literal["stack", "channel", "map", "ground_truth", "prediction"]


class LayerRead(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "name": "IRZ",
                    "kind": "stack",
                    "channels": ["intensity", "range", "z_inv"],
                    "png": "/api/v1/scans/7/layers/IRZ.png",
                    "npy": "/api/v1/scans/7/layers/IRZ.npy",
                }
            ]
        }
    )
    name: str
    kind: LayerKind
    channels: list[str]
    png: str | None
    npy: str | None
