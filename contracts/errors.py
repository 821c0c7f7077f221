"""The two ways a use case refuses a job, as the workers see them (the API answers them as 404
and 409): what the job names is gone, or another writer got there first."""

from __future__ import annotations

from spherelabel.errors import SphereLabelError


class Gone(SphereLabelError):
    """A row the call names does not exist (any more: deleted while the job ran)."""


class Contended(SphereLabelError):
    """Another writer changed the row first (a concurrent save or promotion): retry or give up."""
