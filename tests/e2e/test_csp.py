"""The app works under its Content-Security-Policy: logging in, the projects list, painting and
saving, the review queue and the jobs view raise no CSP violation in a real browser, and every
response carries the security headers."""

from __future__ import annotations

import time
import urllib.request
from typing import Any

import pytest

from .conftest import Seeded, login

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 860}
# Recorded before any page script runs (Playwright injects it outside the page's CSP).
COLLECT = """
window.__csp = [];
document.addEventListener("securitypolicyviolation", (e) => {
  window.__csp.push(`${e.violatedDirective} ${e.blockedURI} ${e.sourceFile}:${e.lineNumber}`);
});
"""


def wait_until(page: Any, expression: str, timeout_s: float = 30.0) -> None:
    """Poll ``expression`` from here (``wait_for_function`` evaluates it with the page's eval,
    which the CSP under test forbids)."""
    deadline = time.monotonic() + timeout_s
    while not page.evaluate(expression):
        assert time.monotonic() < deadline, f"timed out waiting for {expression}"
        time.sleep(0.1)


def violations(page: Any, console: list[str]) -> list[str]:
    return list(page.evaluate("window.__csp")) + [
        m for m in console if "Content Security Policy" in m or "Refused to" in m
    ]


def test_no_csp_violation_while_logging_in_painting_reviewing_and_opening_jobs(
    seeded: Seeded, browser: Any
) -> None:
    ctx = browser.new_context(viewport=VIEW, bypass_csp=False)  # the policy applies here
    ctx.add_init_script(COLLECT)
    console: list[str] = []
    ctx.on("console", lambda msg: console.append(msg.text))
    page = login(ctx, seeded.server, "ana")
    url = seeded.server.url
    page.wait_for_selector(f"[data-scan-row='{seeded.scan['id']}'] canvas.thumb")
    # the class swatches and progress bars are styled through the CSSOM, not style attributes
    swatch = page.eval_on_selector(".swatches i", "e => getComputedStyle(e).backgroundColor")
    assert swatch not in ("", "rgba(0, 0, 0, 0)"), swatch
    seen = violations(page, console)

    page.goto(f"{url}/#/scan/{seeded.scan['id']}")
    page.wait_for_selector("#view[data-view=annotate]", timeout=30_000)
    wait_until(page, "window.__annotate !== undefined")
    x0, y0 = page.evaluate("window.__annotate.toClient(10, 40)")
    x1, y1 = page.evaluate("window.__annotate.toClient(10, 60)")
    page.keyboard.press("2")
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=8)
    page.mouse.up()
    assert int(page.evaluate("window.__annotate.labelAt(10, 50)")) == 2
    page.keyboard.press("Control+s")
    page.wait_for_selector("#save-state[data-state=saved]", timeout=20_000)
    seen += violations(page, console)

    page.goto(f"{url}/#/review/{seeded.project['id']}")
    page.wait_for_selector("#view[data-view=review]")
    page.wait_for_timeout(500)  # thumbnails of the items load
    seen += violations(page, console)
    page.goto(f"{url}/#/jobs/{seeded.project['id']}")
    page.wait_for_selector("#view[data-view=jobs]")
    page.wait_for_timeout(500)
    seen += violations(page, console)
    ctx.close()
    assert not seen, seen


@pytest.mark.parametrize("path", ["/", "/js/app.js", "/api/v1/health", "/api/v1/auth/me"])
def test_every_response_carries_the_security_headers(seeded: Seeded, path: str) -> None:
    req = urllib.request.Request(f"{seeded.server.url}{path}")
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            headers = r.headers
    except urllib.error.HTTPError as e:  # /auth/me without a token: 401, headers all the same
        headers = e.headers
    csp = headers["Content-Security-Policy"]
    assert "script-src 'self'" in csp and "unsafe-inline" not in csp
    assert "frame-ancestors 'none'" in csp
    assert headers["X-Content-Type-Options"] == "nosniff"
    assert headers["X-Frame-Options"] == "DENY"
    assert headers["Referrer-Policy"] == "no-referrer"
