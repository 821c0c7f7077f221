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


def _garbage_body(op: dict[str, Any]) -> tuple[bytes, str] | None:
    """A body the operation's parser cannot read, with the content type it documents."""
    content = op.get("requestBody", {}).get("content", {})
    if "application/json" in content:
        return b'{"not": json', "application/json"
    if "multipart/form-data" in content:
        return b"--x\r\nnot a part", "multipart/form-data; boundary=x"
    if "application/x-www-form-urlencoded" in content:
        return b"%zz=%", "application/x-www-form-urlencoded"
    return None


def test_authentication_runs_before_body_parsing(
    client: TestClient, accounts: dict[Role, Account]
) -> None:
    """A malformed body is 401 without a token and 403 for a role too low, never 422 first. On
    a project-scoped path (here an id nobody has) the low caller is a non-member: 404, as the
    route's guard answers (the role inside a project: test_membership); where the body names the
    project, only authentication comes first."""
    checked = 0
    for method, path, op in operations(client):
        garbage = _garbage_body(op)
        if garbage is None or (method, path) in PUBLIC:
            continue
        body, ctype = garbage
        r = client.request(
            method.upper(), concrete(path), content=body, headers={"Content-Type": ctype}
        )
        assert r.status_code == 401, (method, path, r.status_code, r.text[:200])
        assert r.json()["code"] == "not_authenticated"
        role = Role(op["x-required-role"])
        if role in BELOW:
            low = accounts[BELOW[role]].headers
            r = client.request(
                method.upper(), concrete(path), content=body, headers={**low, "Content-Type": ctype}
            )
            want = 403
            if op.get("x-project-scoped"):  # by the path: a non-member; by the body: unknown yet
                want = 404 if "_id}" in path else 422
            assert r.status_code == want, (method, path, r.status_code, r.text[:200])
        checked += 1
    assert checked >= 10


def test_every_422_is_documented_and_answered_as_a_problem(
    client: TestClient, curator: Account
) -> None:
    spec = client.app.openapi()  # type: ignore[attr-defined]
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            if "422" in op["responses"]:
                schema = op["responses"]["422"]["content"]["application/json"]["schema"]
                assert schema == {"$ref": "#/components/schemas/Problem"}, (method, path)
    bad = {"type": "train", "payload": {"project_id": "seven"}}
    r = client.post("/api/v1/jobs", json=bad, headers=curator.headers)
    assert r.status_code == 422
    body = r.json()
    assert isinstance(body["detail"], str) and body["code"] == "validation_error"
    assert body["errors"] and all(isinstance(e["msg"], str) for e in body["errors"])
    garbled = client.post(
        "/api/v1/jobs",
        content=b"{oops",
        headers={**curator.headers, "Content-Type": "application/json"},
    )
    assert garbled.status_code == 422 and isinstance(garbled.json()["detail"], str)


def test_options_answers_every_api_path_with_its_methods(client: TestClient) -> None:
    spec = client.app.openapi()  # type: ignore[attr-defined]
    for path, ops in spec["paths"].items():
        r = client.options(concrete(path))
        assert r.status_code == 204, (path, r.status_code)
        allow = {m.strip() for m in r.headers["allow"].split(",")}
        assert {m.upper() for m in ops} | {"OPTIONS"} <= allow, (path, allow)
    missing = client.options("/api/v1/no-such-thing")
    assert missing.status_code == 404 and missing.json()["code"] == "not_found"


def test_booleans_in_bodies_are_json_booleans(client: TestClient, admin: Account) -> None:
    spec = client.app.openapi()  # type: ignore[attr-defined]
    props = spec["components"]["schemas"]["UserUpdate"]["properties"]
    assert {"type": "boolean"} in props["active"]["anyOf"]
    from .conftest import unique

    r = client.post(
        "/api/v1/users",
        json={"name": unique("flag"), "role": "annotator", "password": "long enough pw"},
        headers=admin.headers,
    )
    assert r.status_code == 201, r.text
    uid = r.json()["id"]
    for wrong in (1, 0, "true", "yes"):
        r = client.patch(f"/api/v1/users/{uid}", json={"active": wrong}, headers=admin.headers)
        assert r.status_code == 422, (wrong, r.text)
    r = client.patch(f"/api/v1/users/{uid}", json={"active": False}, headers=admin.headers)
    assert r.status_code == 200 and r.json()["active"] is False
