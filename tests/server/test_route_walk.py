"""Walks every operation of the OpenAPI: 401 without a token, 403 for a role below the one it
documents (``x-required-role``; for ``x-project-scoped`` operations the role in the project,
walked in test_membership.py), and the documented role gets past the guard."""

from __future__ import annotations

import re
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.db import Role

from .conftest import Account

PUBLIC = {("get", "/api/v1/health"), ("post", "/api/v1/auth/login")}
BELOW = {Role.curator: Role.annotator, Role.admin: Role.curator}


def operations(client: TestClient) -> list[tuple[str, str, dict[str, Any]]]:
    spec = client.app.openapi()  # type: ignore[attr-defined]
    return [
        (method, path, op)
        for path, ops in spec["paths"].items()
        for method, op in ops.items()
        if method in {"get", "post", "put", "patch", "delete"}
    ]


def concrete(path: str) -> str:
    """Fill path parameters: ids with a number nobody has, names with a plausible layer."""
    return re.sub(r"\{name\}", "IRZ", re.sub(r"\{\w+_id\}|\{version\}", "987654", path))


def call(client: TestClient, method: str, path: str, headers: dict[str, str]) -> Any:
    return client.request(method.upper(), concrete(path), headers=headers)


def test_every_operation_documents_its_role(client: TestClient) -> None:
    ops = operations(client)
    assert len(ops) > 40
    for method, path, op in ops:
        role = op.get("x-required-role")
        if (method, path) in PUBLIC:
            assert role is None, (method, path)
        else:
            assert role in {r.value for r in Role}, (method, path)
            assert "401" in op["responses"] and "403" in op["responses"], (method, path)


def test_without_a_token_every_protected_operation_is_401(client: TestClient) -> None:
    for method, path, _ in operations(client):
        if (method, path) in PUBLIC:
            continue
        r = call(client, method, path, {})
        assert r.status_code == 401, (method, path, r.status_code, r.text[:200])
        assert r.json()["code"] == "not_authenticated"
        bad = call(client, method, path, {"Authorization": "Bearer slt_not_a_token"})
        assert bad.status_code == 401, (method, path)


@pytest.mark.parametrize("needed", [Role.curator, Role.admin])
def test_a_lower_role_is_403_and_the_documented_role_passes(
    client: TestClient, accounts: dict[Role, Account], needed: Role
) -> None:
    checked = 0
    for method, path, op in operations(client):
        if op.get("x-required-role") != needed.value or op.get("x-project-scoped"):
            continue  # a project role is checked in a project: see test_membership.py
        low = call(client, method, path, accounts[BELOW[needed]].headers)
        assert low.status_code == 403, (method, path, low.status_code, low.text[:200])
        assert low.json()["code"] == "forbidden" and needed.value in low.json()["detail"]
        ok = call(client, method, path, accounts[needed].headers)
        assert ok.status_code not in (401, 403), (method, path, ok.text[:200])
        assert ok.status_code < 500, (method, path, ok.text[:200])
        checked += 1
    assert checked >= 2  # creating projects, listing import files (the rest are per project)


def test_annotator_operations_pass_the_guard_for_an_annotator(
    client: TestClient, annotator: Account
) -> None:
    for method, path, op in operations(client):
        if op.get("x-required-role") != "annotator" or path.endswith("/logout"):
            continue
        r = call(client, method, path, annotator.headers)
        assert r.status_code not in (401, 403) and r.status_code < 500, (method, path, r.text[:200])
        if r.status_code >= 400:
            assert r.json()["detail"], (method, path)  # 4xx always name the problem
