"""Server configuration: one pydantic-settings ``Settings``, built by ``get_settings()``, injected.

Every value comes from ``SPHERELABEL_*`` environment variables or a ``.env`` file; nothing is read
at import time. Paths left empty derive from ``data_dir`` (the SQLite database, the Huey queue).
"""

from __future__ import annotations

import os
import secrets
from functools import lru_cache
from pathlib import Path
from typing import Annotated

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix="SPHERELABEL_", env_file=".env", env_file_encoding="utf-8", extra="ignore"
    )

    data_dir: Path = Field(Path("./data"), description="blobs, caches, default SQLite files")
    database_url: str = Field(
        "", description="SQLAlchemy URL; empty = SQLite file data_dir/spherelabel.db in WAL mode"
    )
    queue_url: str = Field("", description="job queue; empty = Huey SQLite file data_dir/queue.db")
    max_upload_bytes: int = Field(
        8 * 2**30, gt=0, description="largest accepted scan upload or model import"
    )
    max_request_bytes: int = Field(
        64 * 2**20, gt=0, description="largest body of any request but a scan upload (masks, JSON)"
    )
    secret_key: SecretStr | None = Field(
        None, description="HMAC key for token digests; empty = generated once into data_dir"
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="allowed browser origins, comma separated"
    )
    import_dir: Path | None = Field(
        None, description="server-side folder scans may be registered from (never any other path)"
    )
    frontend_dir: Path | None = Field(None, description="static frontend; empty = packaged one")
    session_hours: float = Field(12.0, gt=0, description="lifetime of a login token")
    login_throttle: bool = Field(
        True, description="throttle failed logins per user and per client address (429)"
    )
    login_free_failures_user: int = Field(
        5, ge=1, description="failed logins of one user name before waits start"
    )
    login_free_failures_address: int = Field(
        20, ge=1, description="failed logins from one client address before waits start"
    )
    login_backoff_base_s: float = Field(
        1.0, gt=0, description="first wait after the free failures; doubles with each failure"
    )
    login_backoff_max_s: float = Field(900.0, gt=0, description="longest wait")
    login_hash_slots: int = Field(
        4, ge=1, description="password hashes (argon2, 64 MiB each) one process runs at once"
    )
    login_hash_wait_s: float = Field(
        60.0, gt=0, description="a login waiting longer for a hash slot gets 503"
    )
    temp_max_age_h: float = Field(
        6.0,
        ge=0,
        description="storage gc and worker start delete temp files (data_dir/tmp) untouched "
        "this long that no live process holds",
    )
    sqlite_busy_timeout_s: float = Field(30.0, gt=0)
    migrate_on_start: bool = Field(True, description="apply Alembic migrations when the app starts")
    sse_poll_s: float = Field(
        0.5, gt=0, description="how often event streams re-read (the job row, the presence files)"
    )
    file_cache_mb: int = Field(
        256,
        ge=0,
        description="per server process: memory for copies of small stored files (layer PNGs, "
        "masks) served without a disk read; 0 = always read from disk",
    )

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: object) -> object:
        if isinstance(value, str):
            return [v.strip() for v in value.split(",") if v.strip()]
        return value

    @property
    def sqlalchemy_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'spherelabel.db').resolve()}"

    @property
    def database_missing(self) -> bool:
        """The default SQLite file is not there (connecting would create an empty one)."""
        return not self.database_url and not (self.data_dir / "spherelabel.db").is_file()

    @property
    def huey_url(self) -> str:
        return self.queue_url or f"sqlite:///{(self.data_dir / 'queue.db').resolve()}"

    @property
    def is_sqlite(self) -> bool:
        return self.sqlalchemy_url.startswith("sqlite")

    def secret_bytes(self) -> bytes:
        """The token-digest key: the configured one, else one generated once into the data dir."""
        if self.secret_key is not None and self.secret_key.get_secret_value():
            return self.secret_key.get_secret_value().encode()
        path = self.data_dir / "secret_key"
        if not path.exists():
            self.data_dir.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".tmp{os.getpid()}")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(secrets.token_urlsafe(48))
                fh.flush()
                os.fsync(fh.fileno())
            try:
                os.link(tmp, path)  # first writer wins; never overwrite a key in use
            except FileExistsError:
                pass
            finally:
                tmp.unlink()
        return path.read_text().strip().encode()


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings (from the environment and ``.env``), built on first use."""
    return Settings()
