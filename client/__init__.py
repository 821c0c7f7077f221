"""The SphereLabel API for scripts: ``Client`` (typed, retrying, streaming) and the errors it
raises. ``spherelabel remote …`` is its command line (``client.cli``)."""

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
