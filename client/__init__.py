"""The SphereLabel API for scripts: ``Client`` (typed, retrying, streaming) and the errors it
raises. ``spherelabel remote …`` is its command line (``client.cli``).

The names load on first use (PEP 562): the client's schemas come from the server (pydantic
models whose enums live beside its tables), so ``import client.cli`` — which the console script
does to build its parser — must not pull them in.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .api import Client, LabelMask, SavedLabels
    from .errors import (
        ClientError,
        Conflict,
        JobFailed,
        NotAuthenticated,
        NotFound,
        Refused,
        ServerFault,
        ServerUnreachable,
        VersionConflict,
    )
    from .transport import NO_RETRY, RetryPolicy
    from .uploads import Uploaded, file_sha256, upload_batch, upload_file

_HOME = {
    **dict.fromkeys(("Client", "LabelMask", "SavedLabels"), "api"),
    **dict.fromkeys(
        (
            "ClientError",
            "Conflict",
            "JobFailed",
            "NotAuthenticated",
            "NotFound",
            "Refused",
            "ServerFault",
            "ServerUnreachable",
            "VersionConflict",
        ),
        "errors",
    ),
    **dict.fromkeys(("NO_RETRY", "RetryPolicy"), "transport"),
    **dict.fromkeys(("Uploaded", "file_sha256", "upload_batch", "upload_file"), "uploads"),
}

__all__ = [
    "NO_RETRY",
    "Client",
    "ClientError",
    "Conflict",
    "JobFailed",
    "LabelMask",
    "NotAuthenticated",
    "NotFound",
    "Refused",
    "RetryPolicy",
    "SavedLabels",
    "ServerFault",
    "ServerUnreachable",
    "Uploaded",
    "VersionConflict",
    "file_sha256",
    "upload_batch",
    "upload_file",
]


def __getattr__(name: str) -> Any:
    try:
        home = _HOME[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    return getattr(import_module(f".{home}", __name__), name)
