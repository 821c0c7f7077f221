"""Request body limits as a pure ASGI middleware, answering with the API's JSON problems.

Scan uploads (``POST …/projects/{id}/scans``) and model imports (``POST …/projects/{id}/models``:
the paper's members are 50–100 MB each) may be as large as ``max_upload_bytes``; every other body
(masks, JSON) at most ``max_request_bytes``. A declared Content-Length over the limit is
refused before the app runs; a chunked body is counted as it streams and cut with 413 at the limit.
"""

from __future__ import annotations

import json
import re

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

UPLOAD_PATH = re.compile(r"^/api/v1/projects/[^/]+/(scans|models)/?$")


class BodyLimit:
    def __init__(self, app: ASGIApp, *, default_bytes: int, upload_bytes: int) -> None:
        self.app = app
        self.default_bytes = default_bytes
        self.upload_bytes = upload_bytes

    def _limit(self, scope: Scope) -> int:
        upload = scope["method"] == "POST" and UPLOAD_PATH.match(scope["path"])
        return self.upload_bytes if upload else self.default_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self._limit(scope)
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await _problem(
                send,
                f"the request body has {int(declared):,} bytes, over the limit of {limit:,}",
                limit,
            )
            return
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:  # handled by the app's handlers like any HTTP error
                    raise HTTPException(
                        413, f"the request body passed the limit of {limit:,} bytes"
                    )
            return message

        await self.app(scope, counted, send)


async def _problem(send: Send, detail: str, limit: int) -> None:
    body = json.dumps({"detail": detail, "code": "too_large", "limit": limit}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
