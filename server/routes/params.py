"""Path parameters shared by the routers (ids bounded as in ``schemas.ids``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Path

from ..schemas.ids import MAX_ID

PathId = Annotated[int, Path(ge=1, le=MAX_ID)]
