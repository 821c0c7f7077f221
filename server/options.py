"""``OPTIONS`` on every API path: 204 with ``Allow`` listing the path's methods (404 for a path
the API does not have), without a token, as HTTP expects. The methods come from the OpenAPI
document (what the API promises), matched by its path templates. A pure ASGI middleware inside
the CORS one, so a browser's CORS preflight is still answered there when origins are set."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from typing import Any

from starlette.types import ASGIApp, Receive, Scope, Send

from .deps import API_PREFIX

_HTTP_METHODS = {"get", "put", "post", "delete", "patch", "head"}


def path_table(spec: dict[str, Any]) -> list[tuple[re.Pattern[str], frozenset[str]]]:
    """(path regex, methods) of every path of an OpenAPI document."""
    table = []
    for template, operations in spec.get("paths", {}).items():
        parts = re.split(r"(\{[^}/]+\})", template)
        regex = "".join("[^/]+" if p.startswith("{") else re.escape(p) for p in parts)
        methods = {m.upper() for m in operations if m in _HTTP_METHODS}
        if "GET" in methods:
            methods.add("HEAD")
        table.append((re.compile(f"^{regex}/?$"), frozenset(methods)))
    return table


class Options:
    def __init__(self, app: ASGIApp, *, spec: Callable[[], dict[str, Any]]) -> None:
        self.app = app
        self.spec = spec
        self._table: list[tuple[re.Pattern[str], frozenset[str]]] | None = None

    def allowed(self, path: str) -> set[str]:
        if self._table is None:
            self._table = path_table(self.spec())
        return {m for regex, methods in self._table if regex.match(path) for m in methods}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["method"] != "OPTIONS"
            or not scope["path"].startswith(API_PREFIX + "/")
        ):
            await self.app(scope, receive, send)
            return
        methods = self.allowed(scope["path"])
        if not methods:
            body = json.dumps({"detail": "no such API path", "code": "not_found"}).encode()
            headers = [(b"content-type", b"application/json")]
            await send({"type": "http.response.start", "status": 404, "headers": headers})
            await send({"type": "http.response.body", "body": body})
            return
        allow = ", ".join(sorted(methods | {"OPTIONS"}))
        await send(
            {"type": "http.response.start", "status": 204, "headers": [(b"allow", allow.encode())]}
        )
        await send({"type": "http.response.body", "body": b""})
