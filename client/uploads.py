"""Uploading scan files: idempotent (a file whose content the project holds is not sent again),
streamed in bounded memory (1 MiB at a time, whatever the size), and batches that go on past a
refused file.

Idempotence is by content: the client hashes the file (SHA-256, streamed) and asks
``GET /projects/{id}/scans?source_sha256=`` — the server stores every upload under the same hash.
A connection dropped while the body was being sent is followed by that same question before the
file is sent again, so an upload the server completed is never doubled.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from server.schemas.scans import ScanRead
from spherelabel.progress import ProgressFn, no_progress

from .errors import ClientError, NotAuthenticated, NotFound, Refused, ServerUnreachable

if TYPE_CHECKING:
    from .api import Client

CHUNK = 1 << 20


def file_sha256(path: Path, progress: ProgressFn = no_progress) -> str:
    """The lower-case hex SHA-256 of a file, read 1 MiB at a time."""
    digest = hashlib.sha256()
    size = max(path.stat().st_size, 1)
    done = 0
    with path.open("rb") as fh:
        while chunk := fh.read(CHUNK):
            digest.update(chunk)
            done += len(chunk)
            progress(done / size, "hashing")
    return digest.hexdigest()


def check_content(client: Client, project_id: int, path: Path) -> tuple[str, list[ScanRead]]:
    """The file's SHA-256 and the project's scans stored from that content (none: send it)."""
    sha = file_sha256(path)
    return sha, client.scans(project_id, source_sha256=sha)


def _chunks(path: Path, progress: ProgressFn) -> Iterator[bytes]:
    size = max(path.stat().st_size, 1)
    sent = 0
    with path.open("rb") as fh:
        while chunk := fh.read(CHUNK):
            sent += len(chunk)
            yield chunk
            progress(sent / size, "sending")


@dataclass
class Uploaded:
    """One file's outcome: ``status`` uploaded / skipped (the project holds its content) /
    refused (the server said no: bad file, name taken, too large) / failed (no answer, 5xx)."""

    path: Path
    bytes: int
    status: str
    sha256: str = ""
    scans: list[ScanRead] = field(default_factory=list)
    error: str = ""


def upload_file(
    client: Client,
    project_id: int,
    path: Path,
    *,
    name: str | None = None,
    import_labels: bool = True,
    scanner_position: Sequence[float] | None = None,
    skip_existing: bool = True,
    checked: tuple[str, list[ScanRead]] | None = None,
    progress: ProgressFn = no_progress,
) -> Uploaded:
    """Send one file as the raw request body; its scans (queued for ingest). With
    ``skip_existing``, a file whose content the project holds is not sent (``skipped``);
    ``checked``: what ``check_content`` found already."""
    size = path.stat().st_size
    sha = ""
    if skip_existing:
        sha, held = checked or check_content(client, project_id, path)
        if held:
            return Uploaded(path, size, "skipped", sha, held)
    params: dict[str, str] = {"filename": path.name, "import_labels": str(import_labels).lower()}
    if name:
        params["name"] = name
    if scanner_position is not None:
        params["scanner_position"] = ",".join(repr(float(v)) for v in scanner_position)
    headers = {"Content-Type": "application/octet-stream", "Content-Length": str(size)}
    attempts = max(client.policy.attempts, 1)
    for attempt in range(attempts):
        try:
            reply = client.request(
                "POST",
                f"/projects/{project_id}/scans",
                what=f"upload {path.name}",
                params=params,
                headers=headers,
                body=lambda: _chunks(path, progress),
                resend_after_drop=False,
                timeout=None,  # a multi-GB body takes as long as it takes
            )
            scans = [ScanRead.model_validate(s) for s in reply.json()]
            return Uploaded(path, size, "uploaded", sha or scans[0].source_sha256, scans)
        except ServerUnreachable:
            if attempt + 1 >= attempts:
                raise
            if skip_existing and (held := client.scans(project_id, source_sha256=sha)):
                return Uploaded(path, size, "uploaded", sha, held)  # it landed before the drop
    raise AssertionError("unreachable")  # the loop returns or raises


FATAL = (NotAuthenticated, NotFound, ServerUnreachable)
"""Errors that end a batch (a bad token, the project gone, no server): every further file would
fail the same way."""


def upload_batch(
    client: Client,
    project_id: int,
    paths: Sequence[Path],
    *,
    import_labels: bool = True,
    skip_existing: bool = True,
    on_file: Callable[[int, Path], ProgressFn] | None = None,
    on_done: Callable[[Uploaded], None] | None = None,
) -> list[Uploaded]:
    """Upload ``paths`` one after the other. A refused file (4xx: not a scan, name taken, too
    large) or a failed one (5xx) is recorded and the batch goes on; no answer at all or a bad
    token raises after recording it. ``on_file(index, path)`` gives the file's progress
    callback; ``on_done`` sees each outcome."""
    out: list[Uploaded] = []
    with ThreadPoolExecutor(max_workers=1) as pool:  # the next file is hashed while one is sent

        def ahead(index: int) -> Future[tuple[str, list[ScanRead]]] | None:
            if not skip_existing or index >= len(paths):
                return None
            return pool.submit(check_content, client, project_id, paths[index])

        sent: dict[str, list[ScanRead]] = {}  # content uploaded by this batch (copies in it)
        following = ahead(0)
        for index, path in enumerate(paths):
            current, following = following, ahead(index + 1)
            progress = on_file(index, path) if on_file else no_progress
            try:
                checked = current.result() if current else None
                if checked is not None and checked[0] in sent:
                    checked = (checked[0], sent[checked[0]])
                done = upload_file(client, project_id, path, import_labels=import_labels,
                                   skip_existing=skip_existing, progress=progress,
                                   checked=checked)  # fmt: skip
                if done.status == "uploaded":
                    sent[done.sha256] = done.scans
            except OSError as exc:
                done = Uploaded(path, 0, "refused", error=f"{path}: cannot read ({exc.strerror})")
            except FATAL:
                raise
            except Refused as exc:
                done = Uploaded(path, path.stat().st_size, "refused", error=_reason(exc))
            except ClientError as exc:
                done = Uploaded(path, path.stat().st_size, "failed", error=_reason(exc))
            out.append(done)
            if on_done:
                on_done(done)
    return out


def _reason(exc: ClientError) -> str:
    detail = str(exc.body.get("detail") or exc)
    return f"{detail} (HTTP {exc.status})" if exc.status else detail


def scan_files(paths: Sequence[Path], suffixes: set[str]) -> list[Path]:
    """Files named directly, plus every file under a named folder whose suffix is a scan
    format's (hidden files and folders skipped), sorted, each once."""
    found: list[Path] = []
    for path in paths:
        if path.is_dir():
            found += sorted(
                p
                for p in path.rglob("*")
                if p.is_file()
                and p.suffix.lower() in suffixes
                and not any(part.startswith(".") for part in p.relative_to(path).parts)
            )
        else:
            found.append(path)
    unique: dict[Path, Path] = {}
    for p in found:
        unique.setdefault(p.resolve(), p)
    return list(unique.values())
