"""Where the client finds its server and token: arguments, then ``SPHERELABEL_SERVER`` /
``SPHERELABEL_TOKEN`` (environment or ``.env``, as the server's settings), then the credentials
file ``spherelabel remote login`` writes (``SPHERELABEL_CREDENTIALS``, default
``~/.config/spherelabel/credentials.json``, mode 0600)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from pydantic import BaseModel
from pydantic_settings import BaseSettings, SettingsConfigDict

from spherelabel.errors import ConfigError

DEFAULT_SERVER = "http://127.0.0.1:8000"
API_PREFIX = "/api/v1"


class Credentials(BaseModel):
    server: str
    token: str | None = None


class ClientSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SPHERELABEL_", env_file=".env", extra="ignore")

    server: str | None = None
    token: str | None = None
    credentials: Path = Path("~/.config/spherelabel/credentials.json")

    @property
    def credentials_path(self) -> Path:
        return self.credentials.expanduser()

    def saved(self) -> Credentials | None:
        path = self.credentials_path
        if not path.is_file():
            return None
        try:
            return Credentials.model_validate(json.loads(path.read_text()))
        except (ValueError, OSError) as exc:
            raise ConfigError(
                f"{path} is not a credentials file ({type(exc).__name__})",
                hint="run `spherelabel remote login` again",
            ) from None

    def resolved(self, *, server: str | None, token: str | None) -> Credentials:
        """Arguments win, then the environment, then the saved file (its token only for the
        server it was made for)."""
        saved = None if server and token is not None else self.saved()
        url = server or self.server or (saved.server if saved else None) or DEFAULT_SERVER
        if token is None:
            token = self.token
        if token is None and saved is not None and _same(saved.server, url):
            token = saved.token
        return Credentials(server=url.rstrip("/"), token=token or None)

    def save(self, found: Credentials) -> Path:
        path = self.credentials_path
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(found.model_dump_json(indent=1))
        return path


def _same(a: str, b: str) -> bool:
    return api_base(a) == api_base(b)


def api_base(server: str) -> str:
    """``server`` with ``/api/v1`` (added unless given); a URL without a scheme is refused."""
    url = server.strip().rstrip("/")
    if not url.startswith(("http://", "https://")):
        raise ConfigError(
            f"server URL {server!r} needs http:// or https://", hint="e.g. http://127.0.0.1:8000"
        )
    return url if url.endswith(API_PREFIX) else url + API_PREFIX
