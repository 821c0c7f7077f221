"""Browser tests against the real server: uvicorn in a subprocess on loopback with its own data
dir and SQLite database, a scan ingested in-process (as a worker runs its job), a prediction and
review items recorded through the server's services, and headless Debian Chromium via Playwright.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
# The tests' screenshots prove the page renders; they never overwrite the docs' images, which
# scripts/screenshots.py takes of the real demo. Set the variable to keep them somewhere.
SCREENSHOTS = Path(
    os.environ.get("SPHERELABEL_SCREENSHOT_DIR")
    or Path(tempfile.gettempdir()) / "spherelabel-e2e-screenshots"
)
PASSWORD = "correct horse battery"
USERS = {
    "ana": "annotator",
    "bob": "annotator",
    "cora": "curator",
    "root": "admin",
    "dan": "annotator",  # not a member until test_members adds him
    "eve": "annotator",  # never a member: sees no project
}
MEMBERS = {"ana": "annotator", "bob": "annotator"}  # of the seeded project, besides cora
GRID = {"step_v_deg": 1.0, "step_h_deg": 1.0}  # 135 x 360: ingest in seconds
FEATURES = {"radius": 0.5, "max_neighbors": 20}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class LiveServer:
    """``uvicorn --factory server.app:create_app`` on 127.0.0.1; stop / start keep the data dir."""

    data_dir: Path
    port: int = field(default_factory=_free_port)
    proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def env(self) -> dict[str, str]:
        return {
            **os.environ,
            "SPHERELABEL_DATA_DIR": str(self.data_dir),
            "SPHERELABEL_SECRET_KEY": "e2e-secret-key",
            "SPHERELABEL_FRONTEND_DIR": str(ROOT / "frontend"),
            "SPHERELABEL_SSE_POLL_S": "0.1",
            "OMP_NUM_THREADS": "1",
        }

    def start(self) -> None:
        log = (self.data_dir / "server.log").open("ab")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uvicorn",
                "--factory",
                "server.app:create_app",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--log-level",
                "warning",
            ],
            cwd=ROOT,
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"server exited: {(self.data_dir / 'server.log').read_text()[-2000:]}"
                )
            try:
                with urllib.request.urlopen(f"{self.url}/api/v1/health", timeout=1) as r:
                    if r.status == 200:
                        return
            except OSError:
                time.sleep(0.2)
        raise RuntimeError("server did not come up in 60 s")

    def kill(self) -> None:
        """SIGKILL, as a crash would."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(10)
            self.proc = None

    def settings(self) -> Any:
        from server.settings import Settings

        return Settings(_env_file=None, data_dir=self.data_dir, secret_key="e2e-secret-key")  # type: ignore[call-arg]


@dataclass
class Seeded:
    server: LiveServer
    project: dict[str, Any]
    scan: dict[str, Any]
    tokens: dict[str, str]
    review_ids: list[int]

    def headers(self, user: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[user]}"}

    def api(
        self,
        user: str,
        method: str,
        path: str,
        body: bytes | None = None,
        headers: dict[str, str] | None = None,
    ) -> tuple[int, Any, bytes]:
        """(status, headers (case-insensitive), body) of an API call."""
        req = urllib.request.Request(
            f"{self.server.url}/api/v1{path}",
            data=body,
            method=method,
            headers={**self.headers(user), **(headers or {})},
        )
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return r.status, r.headers, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.headers, e.read()

    def mask(self, user: str = "ana") -> tuple[np.ndarray, int]:
        """The scan's current mask (H, W) uint8 and its version, through the API."""
        import io

        from PIL import Image

        status, headers, data = self.api(user, "GET", f"/scans/{self.scan['id']}/labels")
        assert status == 200, data
        return np.asarray(Image.open(io.BytesIO(data))), int(headers["X-Label-Version"])

    def save_mask(self, user: str, mask: np.ndarray, base: int) -> int:
        import io
        import json
        import uuid

        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(mask.astype(np.uint8), mode="L").save(buf, format="PNG")
        boundary = uuid.uuid4().hex
        body = (
            (
                f'--{boundary}\r\nContent-Disposition: form-data; name="mask"; filename="m.png"\r\n'
                "Content-Type: image/png\r\n\r\n"
            ).encode()
            + buf.getvalue()
            + f"\r\n--{boundary}--\r\n".encode()
        )
        status, _, data = self.api(
            user,
            "PUT",
            f"/scans/{self.scan['id']}/labels",
            body,
            {"Content-Type": f"multipart/form-data; boundary={boundary}", "If-Match": str(base)},
        )
        assert status == 200, data
        return int(json.loads(data)["version"])


def _prepare(server: LiveServer) -> dict[str, str]:
    """Migrate the database and create the users; their API tokens for direct calls."""
    from server.db import Role
    from server.db.migrate import upgrade
    from server.db.session import Database
    from server.services import users as users_service

    settings = server.settings()
    db = Database.from_settings(settings)
    upgrade(db.engine)
    tokens = {}
    with db.session_factory() as session:
        for name, role in USERS.items():
            user = users_service.create_user(session, name=name, role=Role(role), password=PASSWORD)
            tokens[name], _ = users_service.create_api_token(
                session, settings, user=user, name="e2e", expires_days=None
            )
    db.dispose()
    return tokens


def _seed(server: LiveServer, tokens: dict[str, str], tmp: Path) -> Seeded:
    """A project, an ingested labelled toy scan, a prediction of an active model, review items."""
    import json

    from server.db.session import Database
    from server.services import models as models_service
    from server.services import predictions as predictions_service
    from server.storage import Storage
    from spherelabel.io import write_scan
    from tests.conftest import run_as_worker
    from tests.server.conftest import toy_scan

    seeded = Seeded(server, {}, {}, tokens, [])
    body = json.dumps(
        {
            "name": "mangrove-plots",
            "description": "Toy plots for the browser tests",
            "grid": GRID,
            "features": FEATURES,
        }
    ).encode()
    status, _, data = seeded.api(
        "cora", "POST", "/projects", body, {"Content-Type": "application/json"}
    )
    assert status == 201, data
    seeded.project = json.loads(data)
    for user, role in MEMBERS.items():  # cora made the project: she is its curator
        member = json.dumps({"user": user, "role": role}).encode()
        status, _, data = seeded.api(
            "cora",
            "POST",
            f"/projects/{seeded.project['id']}/members",
            member,
            {"Content-Type": "application/json"},
        )
        assert status == 200, data
    ply = tmp / "plot-01.ply"
    write_scan(toy_scan(), ply)
    status, _, data = seeded.api(
        "cora",
        "POST",
        f"/projects/{seeded.project['id']}/scans?filename=plot-01.ply",
        ply.read_bytes(),
        {"Content-Type": "application/octet-stream"},
    )
    assert status == 201, data
    (scan,) = json.loads(data)
    run_as_worker(server.settings(), int(scan["ingest_job_id"]))
    db = Database.from_settings(server.settings())
    storage = Storage(server.data_dir)
    status, _, data = seeded.api("ana", "GET", f"/scans/{scan['id']}")
    seeded.scan = json.loads(data)
    assert seeded.scan["status"] == "ready", seeded.scan["error"]

    # a prediction: the ground truth with a wrong block, uncertain where it is wrong
    gt, _ = seeded.mask()
    h, w = gt.shape
    pseudo = gt.copy()
    pseudo[60:80, 100:130] = 3
    wrong = pseudo != gt
    rng = np.random.default_rng(0)
    mi = (0.02 + 0.05 * rng.random((h, w)) + 0.6 * wrong).astype(np.float32)
    conf = np.clip(1.0 - mi, 0, 1).astype(np.float32)
    with db.session_factory() as session:
        model = models_service.register_model_version(
            session,
            project_id=seeded.project["id"],
            members=[{"architecture": "unet", "encoder": "resnet18", "stack": "IRZ"}],
            metrics={"miou": 0.71, "oacc": 0.9},
            name="e2e ensemble",
        )
        models_service.promote(session, model_id=model.id)
        predictions_service.record_prediction(
            session,
            storage,
            scan_id=scan["id"],
            model_version_id=model.id,
            maps={
                "pseudo_label": pseudo,
                "mutual_info": mi,
                "confidence": conf,
                "entropy": (mi * 1.5).astype(np.float32),
            },
        )
    db.dispose()
    items = {
        "scan_id": scan["id"],
        "items": [
            {"region": {"row0": 56, "col0": 96, "row1": 84, "col1": 134}, "score": 0.62},
            {
                "region": {"row0": 20, "col0": 350, "row1": 40, "col1": 372},
                "score": 0.31,
            },  # across the seam
            {"region": {"row0": 100, "col0": 200, "row1": 116, "col1": 224}, "score": 0.12},
        ],
    }
    status, _, data = seeded.api(
        "cora", "POST", "/review", json.dumps(items).encode(), {"Content-Type": "application/json"}
    )
    assert status == 201, data
    seeded.review_ids = [int(i["id"]) for i in json.loads(data)]
    return seeded


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    server = LiveServer(tmp_path_factory.mktemp("e2e-data"))
    server.start()
    try:
        yield server
    finally:
        server.kill()


@pytest.fixture(scope="session")
def seeded(live_server: LiveServer, tmp_path_factory: pytest.TempPathFactory) -> Seeded:
    tokens = _prepare(live_server)
    return _seed(live_server, tokens, tmp_path_factory.mktemp("e2e-scans"))


class CspBypassingBrowser:
    """The shared browser whose contexts ignore the app's Content-Security-Policy unless a test
    asks for it (``bypass_csp=False``): Playwright's ``wait_for_function`` polls its predicate
    with ``eval`` in the page, which the policy forbids. test_csp.py runs the app under it."""

    def __init__(self, browser: Any) -> None:
        self._browser = browser

    def new_context(self, **options: Any) -> Any:
        options.setdefault("bypass_csp", True)
        return self._browser.new_context(**options)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._browser, name)


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    from tests.frontend import browser as shared

    yield CspBypassingBrowser(shared.acquire())
    shared.release()


def login(context: Any, server: LiveServer, user: str) -> Any:
    """A page of ``context`` logged in as ``user`` through the login form."""
    page = context.new_page()
    page.goto(f"{server.url}/#/login")
    page.fill("#login-user", user)
    page.fill("#login-password", PASSWORD)
    page.click("#login-submit")
    page.wait_for_selector("#view[data-view=projects]")
    return page


def screenshot(page: Any, name: str) -> None:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / name))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """A failing browser test's report carries the tail of the live server's log (warnings and
    tracebacks of requests the page made), which CI shows with the failure."""
    outcome = yield
    report = outcome.get_result()
    server = getattr(item, "funcargs", {}).get("live_server") or getattr(
        getattr(item, "funcargs", {}).get("seeded"), "server", None
    )
    if report.failed and server is not None:
        log = server.data_dir / "server.log"
        if log.exists():
            report.sections.append(("live server log (tail)", log.read_text()[-4000:]))
