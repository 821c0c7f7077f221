"""Projects: a class schema and the science parameters every scan of it is processed with."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidatorFunctionWrapHandler,
    field_validator,
)

from spherelabel.maps import MapParams
from spherelabel.projection import GridParams
from spherelabel.review import ReviewMap

REVIEW_MAP_HELP = (
    "the ensemble map the review queue is cut from: mutual_info (members disagree; the paper) or "
    "entropy (predictive entropy, also where they agree on being unsure); used from the next "
    "prediction on"
)
MAX_GRID_PIXELS = 32_000_000  # 0.05° over the full sphere is 26 M; beyond, masks stop being usable
DEFAULT_STACKS = ["IRZ_raw", "IRZ", "N3", "CAP", "PCA", "IRZ_N3_CAP"]
ProjectName = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9 _.-]{0,127}$")]
FULL_SPHERE = {"zenith_min_deg": 0.0, "zenith_max_deg": 180.0}
"""A new project's zenith range when it gives no grid: nothing above the scanner is dropped."""


def _checked_grid(value: Any, handler: ValidatorFunctionWrapHandler) -> GridParams:
    try:
        grid: GridParams = handler(value)
        h, w = grid.shape
    except (OverflowError, ZeroDivisionError) as exc:  # absurd steps (1e-300°)
        raise ValueError(f"grid steps out of range: {exc}") from None
    if h * w > MAX_GRID_PIXELS:
        raise ValueError(
            f"grid of {h}×{w} pixels is over the limit of {MAX_GRID_PIXELS:,}: use larger steps"
        )
    return grid


class ProjectCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "name": "mangroves-2024",
                    "description": "Mangrove plots, campaign 2024",
                    "schema_name": "mangrove3d",
                    "grid": {"step_v_deg": 0.25, "step_h_deg": 0.25},
                    "features": {"radius": 0.06},
                    "stacks": ["IRZ", "N3", "CAP"],
                    "review_map": "mutual_info",
                }
            ]
        },
    )
    name: ProjectName
    description: Annotated[str, Field(max_length=4000)] = ""
    schema_name: Annotated[str, Field(min_length=1, max_length=64)] = Field(
        "mangrove3d", description="a built-in class schema (mangrove3d, forestsemantic, ...)"
    )
    class_schema: dict[str, Any] | None = Field(
        None, description="an inline class schema (same fields as the TOML files); wins over name"
    )
    grid: GridParams = Field(
        default_factory=lambda: GridParams.model_validate(FULL_SPHERE),
        description="the spherical grid; default the full sphere (zenith 0–180°) at 0.25°; a "
        "grid given takes GridParams' defaults for what it leaves out (zenith 45–180°)",
    )
    features: dict[str, Any] = Field(
        default_factory=dict, description="FeatureParams overrides (radius, max_neighbors, ...)"
    )
    maps: MapParams = Field(default_factory=lambda: MapParams())
    stacks: Annotated[list[str], Field(min_length=1, max_length=16)] = Field(
        default_factory=lambda: list(DEFAULT_STACKS)
    )
    review_map: ReviewMap = Field("mutual_info", description=REVIEW_MAP_HELP)

    @field_validator("grid", mode="wrap")
    @classmethod
    def _grid(cls, value: Any, handler: ValidatorFunctionWrapHandler) -> GridParams:
        return _checked_grid(value, handler)


class ProjectUpdate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"description": "x"},
                {"review_map": "entropy"},
                {"grid": {"step_v_deg": 0.2, "step_h_deg": 0.4, "zenith_min_deg": 85}},
            ]
        },
    )
    description: Annotated[str, Field(max_length=4000)] | None = None
    review_map: ReviewMap | None = Field(None, description=REVIEW_MAP_HELP)
    grid: GridParams | None = Field(
        None,
        description="a new grid (zenith range, steps per axis), only while the project has no "
        "scan: label masks live on the grid (409 otherwise)",
    )

    @field_validator("grid", mode="wrap")
    @classmethod
    def _grid(cls, value: Any, handler: ValidatorFunctionWrapHandler) -> GridParams | None:
        return None if value is None else _checked_grid(value, handler)


MAX_GUIDELINE_CHARS = 100_000


class GuidelineUpdate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"markdown": "# Mangroves\n\nLabel prop roots as *Trunk*, not *Branch*."}]
        },
    )
    markdown: Annotated[str, Field(max_length=MAX_GUIDELINE_CHARS)]


class GuidelineRead(BaseModel):
    """The project's annotation guideline (Markdown); "" and no date while none was written."""

    markdown: str
    updated_at: datetime | None


class ClassInfo(BaseModel):
    id: int
    name: str
    color: str


class ProjectRead(BaseModel):
    id: int
    name: str
    description: str
    schema_name: str
    classes: list[ClassInfo]
    void: int | None
    grid: dict[str, Any]
    shape: tuple[int, int] = Field(description="(H, W) of every map and mask of the project")
    features: dict[str, Any]
    maps: dict[str, Any]
    stacks: list[str]
    review_map: ReviewMap
    scan_count: int
    created_at: datetime
