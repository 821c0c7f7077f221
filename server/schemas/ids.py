"""Row ids and flags as the API accepts them. Ids: positive and within a 32-bit INTEGER column on
every backend, so an absurd id is a 422, not a database overflow. Flags: JSON booleans only."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

MAX_ID = 2**31 - 1
Id = Annotated[int, Field(ge=1, le=MAX_ID)]
Flag = Annotated[bool, Field(strict=True)]
"""A JSON boolean in a request body: ``true``/``false`` only (not 1, 0 or "true" as a string)."""
