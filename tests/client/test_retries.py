"""Retries against a real HTTP server on loopback that misbehaves on a script: 503 and 429 with
Retry-After, connections closed without an answer. The server counts what reached it, so the
tests see whether a request was sent again."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from email.utils import formatdate
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest

from client import Client, RetryPolicy, ServerFault, ServerUnreachable
from client.transport import retry_after_s

QUICK = RetryPolicy(attempts=4, backoff_s=0.05, max_wait_s=5.0)


class Scripted(ThreadingHTTPServer):
    """Answers each request with the next step of ``script``: ("drop",) closes the connection
    without a word, (status, retry_after) answers with that status; JSON ``[]`` when 200."""

    def __init__(self, script: list[tuple[object, ...]]) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.script = script
        self.seen: list[str] = []

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}"


class _Handler(BaseHTTPRequestHandler):
    server: Scripted

    def log_message(self, format: str, *args: object) -> None:  # quiet
        pass

    def _answer(self) -> None:
        length = int(self.headers.get("content-length") or 0)
        if length:
            self.rfile.read(length)
        self.server.seen.append(f"{self.command} {self.path}")
        step = self.server.script.pop(0) if self.server.script else (200, None)
        if step[0] == "drop":
            self.close_connection = True
            self.connection.shutdown(2)
            return
        status, retry_after = step
        body = b"[]" if status == 200 else json.dumps({"detail": "busy", "code": "x"}).encode()
        self.send_response(int(status))  # type: ignore[call-overload]
        if retry_after is not None:
            self.send_header("Retry-After", str(retry_after))
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    do_GET = do_POST = _answer


@pytest.fixture
def scripted() -> Iterator[Scripted]:
    server = Scripted([])
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()


def test_503_with_retry_after_is_waited_for_then_retried(scripted: Scripted) -> None:
    scripted.script[:] = [(503, 1), (503, None)]
    t0 = time.perf_counter()
    with Client(scripted.url, "t", policy=QUICK) as api:
        assert api.projects() == []
    assert time.perf_counter() - t0 >= 1.0
    assert scripted.seen == ["GET /api/v1/projects"] * 3


def test_a_retry_after_beyond_the_patience_is_not_waited_for(scripted: Scripted) -> None:
    scripted.script[:] = [(429, 3600)]
    t0 = time.perf_counter()
    with Client(scripted.url, "t", policy=QUICK) as api, pytest.raises(ServerFault) as err:
        api.projects()
    assert time.perf_counter() - t0 < 2 and err.value.status == 429
    assert len(scripted.seen) == 1


def test_a_dropped_read_is_sent_again(scripted: Scripted) -> None:
    scripted.script[:] = [("drop",), ("drop",)]
    with Client(scripted.url, "t", policy=QUICK) as api:
        assert api.get_json("/projects") == []
    assert len(scripted.seen) == 3


def test_a_post_dropped_after_sending_is_not_sent_again(scripted: Scripted) -> None:
    scripted.script[:] = [("drop",)]
    with Client(scripted.url, "t", policy=QUICK) as api, pytest.raises(ServerUnreachable):
        api.post_json("/jobs", {"type": "export"})
    assert scripted.seen == ["POST /api/v1/jobs"]


def test_retry_after_reads_seconds_and_http_dates() -> None:
    def reply(value: str) -> httpx.Response:
        return httpx.Response(503, headers={"Retry-After": value})

    assert retry_after_s(reply("7")) == 7.0
    later = retry_after_s(reply(formatdate(time.time() + 30, usegmt=True)))
    assert later is not None and 25 <= later <= 31
    assert retry_after_s(reply("soon")) is None


def test_an_upload_dropped_while_sending_asks_by_content_before_sending_again(
    scripted: Scripted, tmp_path: Path
) -> None:
    from client import upload_file

    scripted.script[:] = [(200, None), ("drop",), (200, None), (200, None)]
    path = tmp_path / "plot.ply"
    path.write_bytes(b"x" * 3_000_000)
    with Client(scripted.url, "t", policy=QUICK) as api:
        done = upload_file(api, 1, path)
    assert done.status == "uploaded"
    asked = "GET /api/v1/projects/1/scans?source_sha256=" + done.sha256 + "&limit=500&offset=0"
    sent = "POST /api/v1/projects/1/scans?filename=plot.ply&import_labels=true"
    assert scripted.seen == [asked, sent, asked, sent]
