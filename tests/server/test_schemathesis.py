"""Property-based API fuzzing (schemathesis, bounded): no generated request gets a 500, and every
4xx answer is a Problem (``detail`` and ``code`` strings), request-validation errors included.

It runs against its own app and database per backend (the fuzzer deletes and deactivates at
random), as an admin, in-process through ASGI. Live event streams are left out: they stay open
while a job runs (tests/server/test_jobs.py covers them).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings

from server.app import create_app
from server.db import Role
from server.services import models as models_service
from server.services import predictions as predictions_service
from server.services import users as users_service

from .conftest import BACKENDS, Account, app_settings, fresh_database, ingested, make_account

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=BACKENDS)
def fuzz_client(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[TestClient]:
    folder = tmp_path_factory.mktemp(f"fuzz-{request.param}")
    with fresh_database(request.param, folder) as url:
        with TestClient(create_app(app_settings(url, folder))) as client:
            yield client
        client.app.state.db.dispose()  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def fuzz_admin(fuzz_client: TestClient, synthetic_ply: Path) -> Account:
    """The fuzzer's account, and rows with small ids for it to hit: a ready scan with labels,
    a model version with a prediction, review items, a job."""
    state = fuzz_client.app.state  # type: ignore[attr-defined]
    admin = make_account(state.db, state.settings, Role.admin)
    scan = ingested(fuzz_client, admin, synthetic_ply)
    h, w = int(scan["height"]), int(scan["width"])  # type: ignore[arg-type]
    with state.db.session_factory() as session:
        mv = models_service.register_model_version(
            session,
            project_id=int(scan["project_id"]),
            members=[{"name": "m"}],  # type: ignore[arg-type]
        )
        predictions_service.record_prediction(
            session,
            state.storage,
            scan_id=int(scan["id"]),  # type: ignore[arg-type]
            model_version_id=mv.id,
            maps={
                "pseudo_label": np.ones((h, w), np.uint8),
                "confidence": np.full((h, w), 0.9, np.float32),
                "mutual_info": np.zeros((h, w), np.float32),
            },
        )
    items = [{"region": {"row0": 0, "col0": 0, "row1": 8, "col1": 8}, "score": 0.5}] * 3
    fuzz_client.post(
        "/api/v1/review", json={"scan_id": scan["id"], "items": items}, headers=admin.headers
    )
    (Path(state.settings.import_dir) / "a.ply").write_bytes(b"ply\nnot really\n")
    return admin


@pytest.fixture(scope="module")
def api_schema(fuzz_client: TestClient) -> schemathesis.BaseSchema:
    return schemathesis.openapi.from_asgi("/openapi.json", fuzz_client.app).exclude(
        path_regex=r".*/events$"
    )


def _fresh_admin_headers(state: Any, admin: Account) -> dict[str, str]:
    """Undo what the previous operation's fuzzing may have done to the admin (deactivated,
    demoted, logged out) and give a new token."""
    with state.db.session_factory() as session:
        user = users_service.update_user(session, user_id=admin.id, role=Role.admin, active=True)
        token, _ = users_service.create_api_token(
            session, state.settings, user=user, name="fuzz", expires_days=None
        )
    return {"Authorization": f"Bearer {token}"}


def _is_problem(response: Any) -> bool:
    """A JSON body ``{"detail": str, "code": str, ...}`` (the documented Problem schema)."""
    try:
        body = response.json()
    except ValueError:
        return False
    return (
        isinstance(body, dict)
        and isinstance(body.get("detail"), str)
        and isinstance(body.get("code"), str)
    )


def test_no_request_gets_a_server_error(
    api_schema: schemathesis.BaseSchema, fuzz_admin: Account
) -> None:
    """Every operation, 20 generated cases each (schemathesis' pytest plugin does not load
    under this pytest, so operations are driven through their hypothesis strategies)."""
    failures: list[str] = []
    operations = [result.ok() for result in api_schema.get_all_operations()]
    assert len(operations) > 40
    state = api_schema.app.state  # type: ignore[attr-defined]
    auth: dict[str, str] = {}
    for operation in operations:
        auth.update(_fresh_admin_headers(state, fuzz_admin))

        @given(case=operation.as_strategy())
        @settings(
            max_examples=20,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def check(case: schemathesis.Case) -> None:
            response = case.call(headers=auth)
            where = f"{case.method} {case.formatted_path} {case.query} -> {response.status_code}"
            if response.status_code >= 500:
                failures.append(f"{where}: {response.text[:300]}")
            elif response.status_code >= 400 and not _is_problem(response):
                failures.append(f"{where}, not a Problem: {response.text[:300]}")

        check()
    assert not failures, "\n".join(failures[:20])
