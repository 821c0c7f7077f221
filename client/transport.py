"""Sending a request with retries: connection drops, 429 and 503 (honouring Retry-After), with
exponential backoff and jitter; errors turned into the client's typed exceptions.

A request is retried only where a second copy cannot do harm: any method when the connection
could not be opened (nothing was sent), reads and If-Match saves (a second save is a 409) on any
drop, and every method on 429/503 (the server refused before doing anything). A POST whose
connection dropped after sending is not re-sent here; uploads ask the server by content first.
"""

from __future__ import annotations

import email.utils
import random
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import httpx

from .errors import (
    ClientError,
    Conflict,
    NotAuthenticated,
    NotFound,
    Refused,
    ServerFault,
    ServerUnreachable,
    VersionConflict,
)

RETRY_STATUSES = {429, 503}
SAFE_METHODS = {"GET", "HEAD", "OPTIONS", "DELETE"}


@dataclass(frozen=True)
class RetryPolicy:
    """``attempts``: tries in all (1 = no retry); the n-th wait is ``backoff_s * 2**n`` (±25 %),
    at most ``max_wait_s``; a Retry-After longer than ``max_wait_s`` is not waited for."""

    attempts: int = 6
    backoff_s: float = 0.25
    max_wait_s: float = 30.0

    def wait(self, attempt: int, retry_after: float | None) -> float:
        if retry_after is not None:
            return retry_after
        base = min(self.backoff_s * 2**attempt, self.max_wait_s)
        return base * random.uniform(0.75, 1.25)


NO_RETRY = RetryPolicy(attempts=1)


def retry_after_s(response: httpx.Response) -> float | None:
    """Retry-After as seconds: delta-seconds or an HTTP date; None if absent or unreadable."""
    value = response.headers.get("retry-after")
    if not value:
        return None
    if value.strip().isdigit():
        return float(value)
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def problem_of(response: httpx.Response) -> dict[str, Any]:
    """The server's problem body ({"detail", "code", ...}); the text when it is not JSON."""
    try:
        body = response.json()
    except ValueError:
        return {"detail": response.text[:300].strip() or response.reason_phrase}
    if isinstance(body, dict) and "detail" in body:
        if not isinstance(body["detail"], str):  # a framework's validation list
            body = {**body, "detail": str(body["detail"])[:300]}
        return body
    return {"detail": str(body)[:300]}


def raise_for(response: httpx.Response, what: str) -> None:
    """The typed error for a 4xx/5xx answer; nothing for a success."""
    if response.status_code < 400:
        return
    body = problem_of(response)
    status = response.status_code
    text = f"{what}: {body['detail']} (HTTP {status})"
    hint = str(body.get("hint") or "")
    cls: type[ClientError]
    if status in (401, 403):
        cls = NotAuthenticated
        if status == 401:
            hint = hint or "check SPHERELABEL_TOKEN or run `spherelabel remote login`"
    elif status == 404:
        cls = NotFound
    elif status == 409:
        cls = VersionConflict if "current_version" in body else Conflict
    elif status < 500 and status != 429:
        cls = Refused
    else:
        cls = ServerFault
    raise cls(text, status=status, body=body, hint=hint)


def send(
    http: httpx.Client,
    method: str,
    url: str,
    *,
    what: str,
    policy: RetryPolicy,
    body: Callable[[], Iterable[bytes] | bytes | None] | None = None,
    resend_after_drop: bool | None = None,
    stream: bool = False,
    sleep: Callable[[float], None] = time.sleep,
    **kwargs: Any,
) -> httpx.Response:
    """``http.request`` with the retries above; raises the typed error of a failed answer.

    ``body``: a factory of the request content, called once per attempt (a streamed file is
    opened again). ``resend_after_drop``: whether a drop after sending may be retried (default:
    safe methods and requests with If-Match). ``stream``: the answer's body is not read (SSE,
    downloads); the caller closes the response."""
    if resend_after_drop is None:
        headers = {k.lower() for k in (kwargs.get("headers") or {})}
        resend_after_drop = method in SAFE_METHODS or "if-match" in headers
    last: Exception | None = None
    for attempt in range(policy.attempts):
        content = body() if body is not None else None
        try:
            request = http.build_request(method, url, content=content, **kwargs)
            response = http.send(request, stream=stream)
        except (httpx.ConnectError, httpx.ConnectTimeout) as exc:
            last = exc
        except (httpx.TransportError, httpx.RemoteProtocolError) as exc:
            last = exc
            if not resend_after_drop:
                break
        else:
            if stream and response.status_code >= 400:
                response.read()
                response.close()
            if response.status_code not in RETRY_STATUSES or attempt + 1 == policy.attempts:
                raise_for(response, what)
                return response
            wait = policy.wait(attempt, retry_after_s(response))
            if wait > policy.max_wait_s:
                raise_for(response, what)
            sleep(wait)
            continue
        if attempt + 1 < policy.attempts:
            sleep(policy.wait(attempt, None))
    reason = f"{type(last).__name__}: {last}" if last else "no answer"
    raise ServerUnreachable(
        f"{what}: no answer from {http.base_url} ({reason})",
        hint="check SPHERELABEL_SERVER (e.g. http://127.0.0.1:8000) and that the server runs",
    )
