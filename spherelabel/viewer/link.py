"""2D <-> 3D linking through the server's focus channel (``/api/v1/scans/{id}/focus``).

The viewer and the annotate page are separate processes; they meet on the server. A
``FocusLink`` runs one daemon thread that long-polls the shown scan's latest *region* focus (a
canvas selection or a review item) and highlights its points (``ViewerApp.highlight_region``); a
point picked in the viewer is posted as a *pixel* focus (row, col; ``source: "viewer"``) for the
canvas to centre on. The link's state is in the GUI's "Server link" text. HTTP is the standard
library's urllib (the core depends on no web client).
"""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request
from collections.abc import Mapping
from typing import Any

from .app import Pick, ViewerApp


class FocusError(Exception):
    """The server could not be reached or refused a focus request."""


def _request(
    base_url: str, token: str, method: str, path: str, body: dict[str, Any] | None, timeout: float
) -> tuple[int, Any]:
    data = None if body is None else json.dumps(body).encode("utf-8")
    req = urllib.request.Request(
        f"{base_url.rstrip('/')}/api/v1{path}",
        data=data,
        method=method,
        headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"},
    )
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            raw = resp.read()
            return resp.status, json.loads(raw) if raw else None
    except urllib.error.HTTPError as exc:
        raise FocusError(f"{method} {path}: HTTP {exc.code}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise FocusError(f"{method} {path}: {exc}") from None


def project_scan_ids(base_url: str, token: str, project_id: int) -> dict[str, int]:
    """Scan name -> server scan id for the scans of project ``project_id``."""
    _, rows = _request(base_url, token, "GET", f"/projects/{project_id}/scans", None, 30.0)
    return {str(row["name"]): int(row["id"]) for row in rows}


class FocusLink:
    """Connect a ``ViewerApp`` to the server's focus channel.

    Args:
        app: the viewer.
        base_url: the server, e.g. ``http://127.0.0.1:8000``.
        token: a bearer token (annotator role or above).
        scan_ids: viewer scan name -> server scan id; scans missing here are not linked.
        wait_s: long-poll length (the server caps it at 25 s).
        retry_s: pause after a failed request.
    """

    def __init__(
        self,
        app: ViewerApp,
        base_url: str,
        token: str,
        scan_ids: Mapping[str, int],
        *,
        wait_s: float = 10.0,
        retry_s: float = 2.0,
    ) -> None:
        self.app = app
        self.base_url = base_url
        self.token = token
        self.scan_ids = dict(scan_ids)
        self.wait_s = wait_s
        self.retry_s = retry_s
        self.seen: dict[int, int] = {}
        """server scan id -> last region seq applied (or skipped)."""
        self.applied: list[dict[str, Any]] = []
        """region focuses highlighted, oldest first."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        gui: Any = app.server.gui
        self.text = gui.add_text("Server link", initial_value=f"{base_url}", disabled=True)
        previous = app.on_pick

        def on_pick(pick: Pick) -> None:
            if previous is not None:
                previous(pick)
            threading.Thread(target=self.post_pixel, args=(pick,), daemon=True).start()

        app.on_pick = on_pick

    # --- viewer -> canvas --------------------------------------------------------------------
    def post_pixel(self, pick: Pick) -> dict[str, Any] | None:
        """Post a picked point's pixel for the canvas; None when not linked or outside the grid."""
        sid = self.scan_ids.get(pick.scan)
        if sid is None or pick.row < 0:
            self.text.value = (
                f"pick not sent: {'no server scan' if sid is None else 'off the grid'}"
            )
            return None
        body = {"kind": "pixel", "row": pick.row, "col": pick.col, "source": "viewer"}
        try:
            _, row = _request(self.base_url, self.token, "POST", f"/scans/{sid}/focus", body, 10.0)
        except FocusError as exc:
            self.text.value = f"pick not sent: {exc}"
            return None
        self.text.value = f"sent pixel ({pick.row}, {pick.col}) to the canvas"
        return dict(row)

    # --- canvas -> viewer --------------------------------------------------------------------
    def poll_once(self, wait_s: float | None = None) -> dict[str, Any] | None:
        """One long poll for the shown scan's region focus; highlights and returns it if new."""
        view = self.app.view
        if view is None or view.name not in self.scan_ids:
            return None
        name, sid = view.name, self.scan_ids[view.name]
        wait = self.wait_s if wait_s is None else wait_s
        after = self.seen.get(sid, 0)
        path = f"/scans/{sid}/focus?kind=region&after={after}&wait={wait:g}"
        status, row = _request(self.base_url, self.token, "GET", path, None, wait + 10.0)
        if status == 204 or row is None:
            return None
        self.seen[sid] = int(row["seq"])
        current = self.app.view
        if current is None or current.name != name:  # the user switched scans meanwhile
            return None
        r0, c0, r1, c1 = (int(v) for v in row["bbox"])
        count = self.app.highlight_region(bbox=(r0, c0, r1, c1))
        self.applied.append(row)
        self.text.value = f"{row['source']} region [{r0}, {c0}, {r1}, {c1}]: {count:,} points"
        return dict(row)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll_once()
            except FocusError as exc:
                self.text.value = f"server link down: {exc}"
                self._stop.wait(self.retry_s)
            except Exception as exc:  # a bad focus must not kill the link thread
                self.text.value = f"focus not shown: {exc}"
                self._stop.wait(self.retry_s)
            else:
                if self.app.view is None or self.app.view.name not in self.scan_ids:
                    self._stop.wait(self.retry_s)

    def start(self) -> FocusLink:
        self._thread = threading.Thread(target=self._run, name="viewer-focus", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop polling (the thread ends after its current long poll, within ``wait_s``)."""
        self._stop.set()
