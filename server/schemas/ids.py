"""Row ids and flags as the API accepts them. Ids: positive and within a 32-bit INTEGER column on
every backend, so an absurd id is a 422, not a database overflow. Flags: JSON booleans only."""

from __future__ import annotations

from contracts.jobs import MAX_ID, Flag, Id

__all__ = ["MAX_ID", "Flag", "Id"]
