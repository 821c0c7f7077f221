"""The frontend's engine modules tested in headless Chromium: the static folder served on
loopback (no API server), modules imported into a blank page and driven with page.evaluate."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from experiments.bench.frontend_bench import static_server

from . import browser


@pytest.fixture(scope="session")
def page() -> Iterator[Any]:
    with static_server() as base:
        pg = browser.acquire().new_page()
        try:
            pg.goto(f"{base}/bench/stroke.html")  # any page of the app's origin
            pg.wait_for_function("window.benchReady === true")
            yield pg
        finally:
            pg.close()
            browser.release()


def run(page: Any, body: str, arg: Any = None) -> Any:
    """Evaluate an async function body with ``m(name)`` importing ``/js/<name>.js``."""
    return page.evaluate(
        f"async (arg) => {{ const m = (n) => import(`/js/${{n}}.js`); {body} }}", arg
    )
