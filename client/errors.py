"""What the client raises: one class per kind of answer a script reacts to differently.

Every error is a ``SphereLabelError`` (one line via ``str()``; the CLI prints it and exits 2) and
carries the HTTP status and the server's problem body (``{"detail", "code", ...}``) when there
was an answer.
"""

from __future__ import annotations

from typing import Any

from spherelabel.errors import SphereLabelError


class ClientError(SphereLabelError):
    """A request failed; ``status`` is the HTTP status (0: no answer), ``body`` the problem."""

    def __init__(
        self, problem: str, *, status: int = 0, body: dict[str, Any] | None = None, hint: str = ""
    ) -> None:
        super().__init__(problem, hint=hint)
        self.status = status
        self.body = body or {}


class ServerUnreachable(ClientError):
    """No answer (wrong URL, server down, connection dropped) after the retries."""


class NotAuthenticated(ClientError):
    """401/403: no token, a bad or expired token, or a role that may not do this."""


class NotFound(ClientError):
    """404: unknown project, scan, job (or one the user is not a member of)."""


class Refused(ClientError):
    """A 4xx the request itself caused (bad file, bad parameter, too large): retrying is futile."""


class Conflict(Refused):
    """409: a name taken, a job that finished, a scan being ingested."""


class VersionConflict(Conflict):
    """409 on a label save: someone saved since ``base``; ``current_version`` is the server's."""

    @property
    def current_version(self) -> int | None:
        value = self.body.get("current_version")
        return int(value) if value is not None else None


class ServerFault(ClientError):
    """5xx after the retries (or a 503/429 whose wait passed the client's patience)."""


class JobFailed(ClientError):
    """A followed job ended ``failed`` or ``cancelled``; ``job`` is its last state."""

    def __init__(self, problem: str, *, job: Any) -> None:
        super().__init__(problem)
        self.job = job
