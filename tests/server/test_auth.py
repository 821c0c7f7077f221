"""Login, bearer tokens, API tokens, revocation, role checks, user administration."""

from __future__ import annotations

from fastapi.testclient import TestClient

from server.db import Role

from .conftest import Account, unique


def test_login_gives_a_working_bearer_token(client: TestClient, annotator: Account) -> None:
    r = client.post(
        "/api/v1/auth/login", data={"username": annotator.name, "password": annotator.password}
    )
    assert r.status_code == 200, r.text
    token = r.json()["access_token"]
    assert r.json()["token_type"] == "bearer" and r.json()["expires_at"]
    me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
    assert me.status_code == 200 and me.json()["name"] == annotator.name
    assert me.json()["role"] == "annotator"


def test_wrong_password_and_unknown_user_are_the_same_401(
    client: TestClient, annotator: Account
) -> None:
    bad = client.post(
        "/api/v1/auth/login", data={"username": annotator.name, "password": "nope-nope"}
    )
    unknown = client.post("/api/v1/auth/login", data={"username": unique("ghost"), "password": "x"})
    assert bad.status_code == unknown.status_code == 401
    assert bad.json() == unknown.json()
    assert bad.json()["code"] == "not_authenticated"


def test_missing_and_garbage_tokens_are_401_with_a_json_body(client: TestClient) -> None:
    for headers in ({}, {"Authorization": "Bearer slt_garbage"}, {"Authorization": "Basic x"}):
        r = client.get("/api/v1/auth/me", headers=headers)
        assert r.status_code == 401, headers
        assert r.json()["detail"] and r.headers["www-authenticate"] == "Bearer"


def test_api_token_lifecycle(client: TestClient, annotator: Account) -> None:
    r = client.post("/api/v1/auth/tokens", json={"name": "batch"}, headers=annotator.headers)
    assert r.status_code == 201, r.text
    created = r.json()
    secret = created["token"]
    assert secret.startswith("slt_") and created["prefix"] == secret[:12]
    h = {"Authorization": f"Bearer {secret}"}
    assert client.get("/api/v1/auth/me", headers=h).status_code == 200
    listed = client.get("/api/v1/auth/tokens", headers=annotator.headers).json()
    assert created["id"] in [t["id"] for t in listed]
    assert all("token" not in t for t in listed)  # secrets are never listed
    r = client.delete(f"/api/v1/auth/tokens/{created['id']}", headers=annotator.headers)
    assert r.status_code == 204
    assert client.get("/api/v1/auth/me", headers=h).status_code == 401


def test_tokens_are_stored_only_as_digests(
    client: TestClient, annotator: Account, database: object
) -> None:
    import sqlalchemy as sa

    from server.db import ApiToken

    with database.session_factory() as session:  # type: ignore[attr-defined]
        digests = session.scalars(sa.select(ApiToken.digest)).all()
    assert annotator.token not in digests and all(len(d) == 64 for d in digests)


def test_logout_revokes_the_session_token(client: TestClient, annotator: Account) -> None:
    r = client.post(
        "/api/v1/auth/login", data={"username": annotator.name, "password": annotator.password}
    )
    h = {"Authorization": f"Bearer {r.json()['access_token']}"}
    assert client.post("/api/v1/auth/logout", headers=h).status_code == 204
    assert client.get("/api/v1/auth/me", headers=h).status_code == 401


def test_someone_elses_token_cannot_be_revoked(
    client: TestClient, annotator: Account, curator: Account
) -> None:
    theirs = client.post("/api/v1/auth/tokens", json={"name": "x"}, headers=curator.headers).json()
    r = client.delete(f"/api/v1/auth/tokens/{theirs['id']}", headers=annotator.headers)
    assert r.status_code == 404


def test_admin_manages_users_and_others_may_not(
    client: TestClient, admin: Account, curator: Account
) -> None:
    body = {"name": unique("new"), "role": "annotator", "password": "long enough pw"}
    assert client.post("/api/v1/users", json=body, headers=curator.headers).status_code == 403
    r = client.post("/api/v1/users", json=body, headers=admin.headers)
    assert r.status_code == 201, r.text
    uid = r.json()["id"]
    again = client.post("/api/v1/users", json=body, headers=admin.headers)
    assert again.status_code == 409 and "exists" in again.json()["detail"]
    r = client.patch(f"/api/v1/users/{uid}", json={"role": "curator"}, headers=admin.headers)
    assert r.json()["role"] == "curator"
    login = client.post(
        "/api/v1/auth/login", data={"username": body["name"], "password": body["password"]}
    )
    assert login.status_code == 200
    client.patch(f"/api/v1/users/{uid}", json={"active": False}, headers=admin.headers)
    h = {"Authorization": f"Bearer {login.json()['access_token']}"}
    assert client.get("/api/v1/auth/me", headers=h).status_code == 401  # deactivated
    assert client.get("/api/v1/users/999999", headers=admin.headers).status_code == 404


def test_roles_are_ordered() -> None:
    assert Role.admin.allows(Role.curator) and Role.curator.allows(Role.annotator)
    assert not Role.annotator.allows(Role.curator) and not Role.curator.allows(Role.admin)
