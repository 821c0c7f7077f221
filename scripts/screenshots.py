"""Screenshots of the running demo for docs/guide.md, taken by headless Chromium (Playwright).

Start the demo first (``make demo``, or ``spherelabel demo --port P --viewer-port Q``), then::

    .venv/bin/python scripts/screenshots.py [--url http://127.0.0.1:8000] [--viewer http://127.0.0.1:8080]

It logs in as the demo user and writes ``docs/img/guide_*.png``: the projects page, the annotate
view of the first scan with the project's guideline open, the curator's guideline editor, the review
queue, the jobs and model versions, and the 3D viewer (WebGL through SwiftShader; skipped with a
message when it does not render). Nothing is changed in the app: the guideline editor is opened
and cancelled, no label is saved.
"""

from __future__ import annotations

import argparse
import json
import sys
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
BASE_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update",
             "--no-first-run"]  # fmt: skip
VIEW = {"width": 1440, "height": 900}


def _api(url: str, path: str, token: str | None = None, form: dict[str, str] | None = None) -> Any:
    data = None if form is None else urllib.parse.urlencode(form).encode()
    req = urllib.request.Request(f"{url}/api/v1{path}", data=data)
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())


def _login(page: Any, url: str, user: str, password: str) -> None:
    page.goto(f"{url}/#/login")
    page.fill("#login-user", user)
    page.fill("#login-password", password)
    page.click("#login-submit")
    page.wait_for_selector("#view[data-view=projects]")


def app_shots(pw: Any, args: argparse.Namespace, out: Path) -> list[Path]:
    token = _api(args.url, "/auth/login", form={"username": args.user, "password": args.password})
    token = token["access_token"]
    projects = {p["name"]: p for p in _api(args.url, "/projects", token)}
    if args.project not in projects:
        sys.exit(f"no project {args.project!r} on {args.url}: run `make demo` first")
    pid = projects[args.project]["id"]
    scans = [s for s in _api(args.url, f"/projects/{pid}/scans", token) if s["status"] == "ready"]
    if not scans:
        sys.exit("the demo project has no ready scan yet")
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=[*BASE_ARGS, "--disable-gpu"])
    shots = []
    try:
        page = browser.new_context(viewport=VIEW).new_page()
        _login(page, args.url, args.user, args.password)

        def shot(name: str) -> None:
            path = out / f"guide_{name}.png"
            page.screenshot(path=str(path))
            shots.append(path)

        page.goto(f"{args.url}/#/projects/{pid}")
        page.wait_for_selector("#view[data-view=projects] table")
        page.wait_for_timeout(1500)  # thumbnails
        shot("projects")
        page.goto(f"{args.url}/#/scan/{scans[0]['id']}")
        page.wait_for_selector("#view[data-view=annotate]")
        page.wait_for_function("window.__annotate !== undefined")
        page.wait_for_timeout(1500)  # base map and overlays
        has_guideline = page.locator("#guideline-panel #guideline-body").count() > 0
        if has_guideline:
            page.evaluate("document.getElementById('guideline-panel').open = true")
        shot("annotate")
        if has_guideline and page.locator("#guideline-edit").is_visible():
            page.click("#guideline-edit")
            shot("guideline_edit")
            page.click("#guideline-cancel")
        page.goto(f"{args.url}/#/review/{pid}")
        page.wait_for_selector("#view[data-view=review]")
        page.wait_for_timeout(2500)  # crops
        shot("review")
        page.goto(f"{args.url}/#/jobs/{pid}")
        page.wait_for_selector("#view[data-view=jobs] table.jobs")
        page.wait_for_timeout(1000)
        shot("jobs")
    finally:
        browser.close()
    return shots


def viewer_shot(pw: Any, args: argparse.Namespace, out: Path) -> Path | None:
    """The viser client; WebGL headless needs SwiftShader (see ../shared/DESIGN.md)."""
    browser = pw.chromium.launch(
        executable_path=CHROMIUM,
        args=[*BASE_ARGS, "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
    )
    try:
        page = browser.new_context(viewport=VIEW).new_page()
        try:
            page.goto(args.viewer, timeout=30_000)
            page.wait_for_selector("canvas", timeout=30_000)
        except Exception as exc:  # the viewer is optional for the guide
            print(f"screenshots: viewer not captured ({exc.__class__.__name__}: {exc})")
            return None
        page.wait_for_timeout(args.viewer_wait_ms)  # the point cloud streams in
        close = page.locator(".mantine-Notification-closeButton")  # the "software WebGL" notice
        for k in range(close.count()):
            close.nth(k).click()
        page.wait_for_timeout(500)
        path = out / "guide_viewer.png"
        page.screenshot(path=str(path))
        return path
    finally:
        browser.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the demo's app")
    p.add_argument("--viewer", default="http://127.0.0.1:8080", help="the demo's 3D viewer")
    p.add_argument("--user", default="demo")
    p.add_argument("--password", default="spherelabel-demo")
    p.add_argument("--project", default="demo")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "img")
    p.add_argument("--viewer-wait-ms", type=int, default=8000)
    args = p.parse_args()
    from playwright.sync_api import sync_playwright

    args.out.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as pw:
        shots = app_shots(pw, args, args.out)
        viewer = viewer_shot(pw, args, args.out)
    for path in [*shots, *([viewer] if viewer else [])]:
        print(f"screenshots: {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
