"""Project membership: the whole matrix, walked over the app's routes, and the members API.

For every operation whose path names a project (or a scan, job, review item or model version of
one) the walk asks: a non-member annotator and a non-member curator get 404 (as for an id that
does not exist), a member below the operation's role 403, a member with it and a global admin get
past the check. Operations that name their project in the body or the query have a case each. A
new route that takes a project-scoped id without the check fails here (it answers outsiders).
Runs on both backends (the ``client`` fixture is parametrised).
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.db import Role
from server.services import models as models_service
from server.services import predictions as predictions_service
from server.settings import Settings
from tests.conftest import run_as_worker

from .conftest import Account, add_member, make_account, new_project, upload
from .test_route_walk import PUBLIC, operations

API = "/api/v1"
SCOPED_IDS = ("project_id", "scan_id", "job_id", "item_id", "model_id")
DENIED = re.compile(r"^(project|scan|job|review item|model version) \d+ does not exist$")
# operations without a project in the path that are not project-scoped (global or filtered)
GLOBAL = {
    ("post", "/api/v1/auth/logout"),
    ("get", "/api/v1/auth/me"),
    ("get", "/api/v1/auth/tokens"),
    ("post", "/api/v1/auth/tokens"),
    ("delete", "/api/v1/auth/tokens/{token_id}"),
    ("get", "/api/v1/users"),
    ("post", "/api/v1/users"),
    ("get", "/api/v1/users/{user_id}"),
    ("patch", "/api/v1/users/{user_id}"),
    ("get", "/api/v1/projects"),  # filtered: test_listings_show_only_the_users_projects
    ("post", "/api/v1/projects"),
    ("get", "/api/v1/imports"),
    ("get", "/api/v1/review"),  # filtered: test_listings_show_only_the_users_projects
    ("get", "/api/v1/jobs"),  # filtered: test_listings_show_only_the_users_projects
}
# project-scoped by body or query: each has a case in test_body_and_query_scoped_operations
BODY_SCOPED = {
    ("post", "/api/v1/jobs"),
    ("post", "/api/v1/review"),
    ("get", "/api/v1/users/assignable"),
}


@dataclass
class World:
    """A project of ``boss`` (its curator), its annotator member ``ann``, outsiders, an admin,
    and one of each id-addressed thing in it."""

    boss: Account
    ann: Account
    outsiders: dict[str, Account]
    admin: Account
    ids: dict[str, int]
    spare_scans: list[int] = field(default_factory=list)
    spare_members: list[Account] = field(default_factory=list)

    def callers(self) -> dict[str, Account]:
        return {"member annotator": self.ann, "member curator": self.boss, "admin": self.admin}


@pytest.fixture(scope="module")
def world(client: TestClient, settings: Settings, synthetic_ply: Path) -> World:
    state = client.app.state  # type: ignore[attr-defined]
    db = state.db

    def account(role: Role) -> Account:
        return make_account(db, settings, role)

    boss, ann = account(Role.curator), account(Role.annotator)
    outsiders = {
        "outsider annotator": account(Role.annotator),
        "outsider curator": account(Role.curator),
    }
    admin = account(Role.admin)
    project = new_project(client, boss, team=False)
    pid = int(project["id"])  # type: ignore[arg-type]
    add_member(client, boss, pid, ann)
    spares = [account(Role.annotator) for _ in range(2)]
    for spare in spares:
        add_member(client, boss, pid, spare)
    (scan,) = upload(client, boss, pid, synthetic_ply)
    run_as_worker(state.settings, int(scan["ingest_job_id"]))  # type: ignore[arg-type]
    sid = int(scan["id"])  # type: ignore[arg-type]
    spare_scans = [
        int(upload(client, boss, pid, synthetic_ply, name=f"spare{i}")[0]["id"])  # type: ignore[arg-type]
        for i in range(2)
    ]
    detail = client.get(f"{API}/scans/{sid}", headers=boss.headers).json()
    h, w = int(detail["height"]), int(detail["width"])
    with db.session_factory() as s:
        mv = models_service.register_model_version(s, project_id=pid, members=[{"name": "m"}])
        predictions_service.record_prediction(
            s,
            state.storage,
            scan_id=sid,
            model_version_id=mv.id,
            maps={
                "pseudo_label": np.full((h, w), 2, np.uint8),
                "mutual_info": np.zeros((h, w), np.float32),
            },
        )
        model_id = mv.id
    region = {"row0": 0, "col0": 0, "row1": 10, "col1": 10}
    r = client.post(
        f"{API}/review",
        json={"scan_id": sid, "items": [{"score": 0.5, "region": region}]},
        headers=boss.headers,
    )
    assert r.status_code == 201, r.text
    ids = {
        "project_id": pid,
        "scan_id": sid,
        "job_id": int(scan["ingest_job_id"]),  # type: ignore[arg-type]
        "item_id": int(r.json()[0]["id"]),
        "model_id": model_id,
    }
    return World(boss, ann, outsiders, admin, ids, spare_scans, spares)


def scoped_operations(client: TestClient) -> list[tuple[str, str, dict[str, Any]]]:
    """Operations with a project-scoped id in the path; DELETEs last, the project's own last."""
    ops = [
        (m, p, op) for m, p, op in operations(client) if any(f"{{{k}}}" in p for k in SCOPED_IDS)
    ]
    return sorted(ops, key=lambda o: (o[0] == "delete", o[1] == "/api/v1/projects/{project_id}"))


def fill(method: str, path: str, world: World, caller: str = "") -> str:
    """The path with the world's ids; a deleting caller gets a scan and a member of its own."""
    ids = dict(world.ids)
    who = list(world.callers()).index(caller) if caller in world.callers() else 0
    if (method, path) == ("delete", "/api/v1/scans/{scan_id}") and caller:
        ids["scan_id"] = world.spare_scans[who % 2]
    out = path
    for key, value in ids.items():
        out = out.replace(f"{{{key}}}", str(value))
    out = out.replace("{user_name}", world.spare_members[who % 2].name)
    return out.replace("{version}", "1").replace("{name}", "IRZ")


def test_every_route_is_project_scoped_or_known_global(client: TestClient) -> None:
    """A new route must either check membership or be listed here as global on purpose."""
    for method, path, op in operations(client):
        if (method, path) in PUBLIC or (method, path) in GLOBAL:
            continue
        scoped = op.get("x-project-scoped") is True
        admin_only = op.get("x-required-role") == "admin"
        if any(f"{{{k}}}" in path for k in SCOPED_IDS):
            assert scoped or admin_only, (method, path, "takes a project-scoped id unchecked")
        else:
            assert scoped and (method, path) in BODY_SCOPED, (method, path, "unknown route")
            assert op["x-required-role"] == "curator", (method, path)


def test_the_membership_matrix_over_every_project_scoped_route(
    client: TestClient, world: World
) -> None:
    ops = scoped_operations(client)
    assert len(ops) >= 40
    allowed_calls = 0
    for method, path, op in ops:
        needed = op["x-required-role"]
        if not op.get("x-project-scoped"):  # admin-only (DELETE /projects/{id}): global guard
            assert needed == "admin", (method, path)
            for who in [*world.outsiders.values(), world.ann, world.boss]:
                r = client.request(method.upper(), fill(method, path, world), headers=who.headers)
                assert r.status_code == 403, (method, path, who.name, r.text[:200])
            continue
        for label, who in world.outsiders.items():
            r = client.request(method.upper(), fill(method, path, world), headers=who.headers)
            assert r.status_code == 404, (method, path, label, r.status_code, r.text[:200])
            assert DENIED.match(r.json()["detail"]), (method, path, label, r.json())
            assert r.json()["code"] == "not_found"
        if needed == "curator":
            r = client.request(method.upper(), fill(method, path, world), headers=world.ann.headers)
            assert r.status_code == 403, (method, path, r.status_code, r.text[:200])
            assert r.json()["code"] == "forbidden" and "curator" in r.json()["detail"]
    for method, path, op in ops:
        passing = ["admin"] if not op.get("x-project-scoped") else ["member curator", "admin"]
        if op["x-required-role"] == "annotator":
            passing.insert(0, "member annotator")
        for label in passing:
            who = world.callers()[label]
            url = fill(method, path, world, label)
            with client.stream(method.upper(), url, headers=who.headers) as r:
                kind = r.headers.get("content-type", "")
                if not kind.startswith("text/event-stream"):  # may never end (presence): head only
                    r.read()
            body = r.json() if "json" in kind and r.content else None
            detail = body.get("detail", "") if isinstance(body, dict) else ""
            assert r.status_code not in (401, 403) and r.status_code < 500, (
                method, url, label, r.status_code, r.text[:200],
            )  # fmt: skip
            assert not (r.status_code == 404 and DENIED.match(str(detail))), (method, url, label)
            allowed_calls += 1
    assert allowed_calls >= 80
    # the project is gone (its own DELETE ran last, by the admin)
    gone = client.get(f"{API}/projects/{world.ids['project_id']}", headers=world.admin.headers)
    assert gone.status_code == 404


def test_an_unknown_id_and_a_foreign_id_answer_alike(client: TestClient, curator: Account) -> None:
    """Non-members learn nothing: a foreign project's scan reads like an id nobody has."""
    outsider_project = new_project(client, curator, team=False)
    stranger = make_account(client.app.state.db, client.app.state.settings, Role.annotator)  # type: ignore[attr-defined]
    foreign = client.get(f"{API}/projects/{outsider_project['id']}", headers=stranger.headers)
    unknown = client.get(f"{API}/projects/987654", headers=stranger.headers)
    assert foreign.status_code == unknown.status_code == 404
    assert foreign.json()["code"] == unknown.json()["code"] == "not_found"
    assert foreign.json()["detail"].replace(str(outsider_project["id"]), "N") == unknown.json()[
        "detail"
    ].replace("987654", "N")


def _project_with_scan(
    client: TestClient, curator: Account, path: Path
) -> tuple[int, int, dict[str, Account]]:
    """A project of ``curator`` (no team) with one ingested scan, a project curator who is a
    global annotator, a project annotator who is a global curator, an outsider and an admin."""
    state = client.app.state  # type: ignore[attr-defined]
    people = {
        "boss": make_account(state.db, state.settings, Role.annotator),
        "ann": make_account(state.db, state.settings, Role.curator),
        "outsider": make_account(state.db, state.settings, Role.curator),
        "admin": make_account(state.db, state.settings, Role.admin),
    }
    pid = int(new_project(client, curator, team=False)["id"])  # type: ignore[arg-type]
    add_member(client, curator, pid, people["boss"], "curator")
    add_member(client, curator, pid, people["ann"], "annotator")
    (scan,) = upload(client, curator, pid, path)
    run_as_worker(state.settings, int(scan["ingest_job_id"]))  # type: ignore[arg-type]
    return pid, int(scan["id"]), people  # type: ignore[arg-type]


def test_body_and_query_scoped_operations(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    """POST /jobs, POST /review and GET /users/assignable name their project in the body or
    query: non-members 404, annotator members 403 (whatever their global role), curator members
    (even global annotators) and admins pass."""
    pid, sid, people = _project_with_scan(client, curator, synthetic_ply)
    region = {"row0": 0, "col0": 0, "row1": 10, "col1": 10}
    items = {"scan_id": sid, "items": [{"score": 1, "region": region}]}
    cases: list[tuple[str, str, dict[str, Any], int]] = [
        ("post", "/jobs", {"json": {"type": "predict", "payload": {"project_id": pid}}}, 201),
        ("post", "/jobs", {"json": {"type": "export", "payload": {"scan_ids": [sid]}}}, 201),
        ("post", "/jobs", {"json": {"type": "refine", "payload": {"scan_id": sid}}}, 201),
        ("post", "/review", {"json": items}, 201),
        ("get", "/users/assignable", {"params": {"project_id": pid}}, 200),
    ]
    assert {(m, f"{API}{p}") for m, p, _, _ in cases} == BODY_SCOPED
    for method, path, kwargs, ok in cases:
        url = f"{API}{path}"
        r = client.request(method.upper(), url, headers=people["outsider"].headers, **kwargs)
        assert r.status_code == 404 and "not exist" in r.json()["detail"], (path, r.text)
        r = client.request(method.upper(), url, headers=people["ann"].headers, **kwargs)
        assert r.status_code == 403 and "curator" in r.json()["detail"], (path, r.text)
        for who in (people["boss"], people["admin"]):
            r = client.request(method.upper(), url, headers=who.headers, **kwargs)
            assert r.status_code == ok, (path, who.name, r.text)
    assignable = client.get(
        f"{API}/users/assignable", params={"project_id": pid}, headers=people["boss"].headers
    )
    names = {p["name"] for p in assignable.json()}
    assert names == {people["boss"].name, people["ann"].name, curator.name}


def test_listings_show_only_the_users_projects(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    pid, sid, people = _project_with_scan(client, curator, synthetic_ply)
    region = {"row0": 0, "col0": 0, "row1": 9, "col1": 9}
    r = client.post(
        f"{API}/review",
        json={"scan_id": sid, "items": [{"score": 1, "region": region}]},
        headers=curator.headers,
    )
    assert r.status_code == 201
    for who, sees in [("ann", True), ("boss", True), ("admin", True), ("outsider", False)]:
        h = people[who].headers
        projects = [p["id"] for p in client.get(f"{API}/projects", headers=h).json()]
        assert (pid in projects) is sees, who
        jobs = client.get(f"{API}/jobs", params={"limit": 1000}, headers=h).json()
        assert any(j["project_id"] == pid for j in jobs) is sees, who
        queue = client.get(f"{API}/review", params={"scan_id": sid}, headers=h).json()
        assert (len(queue) == 1) is sees, who
        for listing in ("/jobs", "/review"):
            r = client.get(f"{API}{listing}", params={"project_id": pid}, headers=h)
            assert r.status_code == (200 if sees else 404), (who, listing)
    outsider_projects = client.get(f"{API}/projects", headers=people["outsider"].headers).json()
    assert outsider_projects == []


def test_members_api_add_update_list_remove_last_curator(
    client: TestClient, curator: Account
) -> None:
    state = client.app.state  # type: ignore[attr-defined]
    ana = make_account(state.db, state.settings, Role.annotator)
    cora = make_account(state.db, state.settings, Role.annotator)
    pid = int(new_project(client, curator, team=False)["id"])  # type: ignore[arg-type]
    url = f"{API}/projects/{pid}/members"
    listed = client.get(url, headers=curator.headers).json()
    assert [(m["user"], m["role"]) for m in listed] == [(curator.name, "curator")]  # the creator
    assert client.get(f"{API}/projects/{pid}", headers=ana.headers).status_code == 404
    r = client.post(url, json={"user": ana.name, "role": "annotator"}, headers=curator.headers)
    assert r.status_code == 200 and r.json()["role"] == "annotator", r.text
    assert r.json()["global_role"] == "annotator" and r.json()["user_id"] == ana.id
    assert client.get(f"{API}/projects/{pid}", headers=ana.headers).status_code == 200
    # an annotator member reads the members but cannot manage them
    assert len(client.get(url, headers=ana.headers).json()) == 2
    r = client.post(url, json={"user": cora.name, "role": "curator"}, headers=ana.headers)
    assert r.status_code == 403 and r.json()["code"] == "forbidden"
    # adding an existing member changes the role: ana curates now, and may add cora
    r = client.post(url, json={"user": ana.name, "role": "curator"}, headers=curator.headers)
    assert r.json()["role"] == "curator"
    r = client.post(url, json={"user": cora.name}, headers=ana.headers)
    assert r.status_code == 200 and r.json()["role"] == "annotator"
    roles = {m["user"]: m["role"] for m in client.get(url, headers=cora.headers).json()}
    assert roles == {curator.name: "curator", ana.name: "curator", cora.name: "annotator"}
    # bad input
    for body, code in [
        ({"user": "nobody-here", "role": "annotator"}, 422),
        ({"user": cora.name, "role": "admin"}, 422),
        ({"user": "bad name!", "role": "annotator"}, 422),
        ({"user": cora.name, "extra": 1}, 422),
    ]:
        r = client.post(url, json=body, headers=curator.headers)
        assert r.status_code == code and r.json()["detail"], (body, r.text)
    assert client.delete(f"{url}/nobody-here", headers=curator.headers).status_code == 404
    # the last curator stays: removing or demoting them is a 409
    assert client.delete(f"{url}/{ana.name}", headers=curator.headers).status_code == 204
    r = client.delete(f"{url}/{curator.name}", headers=curator.headers)
    assert r.status_code == 409 and "last curator" in r.json()["detail"]
    r = client.post(url, json={"user": curator.name, "role": "annotator"}, headers=curator.headers)
    assert r.status_code == 409
    assert client.get(f"{API}/projects/{pid}", headers=ana.headers).status_code == 404  # removed
    r = client.delete(f"{url}/{cora.name}", headers=curator.headers)
    assert r.status_code == 204
    assert client.get(f"{API}/projects/{pid}/scans", headers=cora.headers).status_code == 404
    assert client.delete(f"{url}/{cora.name}", headers=curator.headers).status_code == 404


def test_removing_a_member_returns_their_review_items(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    pid, sid, people = _project_with_scan(client, curator, synthetic_ply)
    region = {"row0": 0, "col0": 0, "row1": 9, "col1": 9}
    (item,) = client.post(
        f"{API}/review",
        json={"scan_id": sid, "items": [{"score": 1, "region": region}]},
        headers=curator.headers,
    ).json()
    ann = people["ann"]
    r = client.post(f"{API}/review/{item['id']}/claim", headers=ann.headers)
    assert r.status_code == 200 and r.json()["assignee_id"] == ann.id
    # a project annotator (a global curator) cannot resolve someone else's item
    r = client.post(
        f"{API}/review/{item['id']}/release", headers=people["boss"].headers
    )  # the project curator (a global annotator) may take it back
    assert r.status_code == 200 and r.json()["status"] == "open"
    assert client.post(f"{API}/review/{item['id']}/claim", headers=ann.headers).status_code == 200
    assert (
        client.delete(
            f"{API}/projects/{pid}/members/{ann.name}", headers=curator.headers
        ).status_code
        == 204
    )
    back = client.get(f"{API}/review/{item['id']}", headers=curator.headers).json()
    assert back["status"] == "open" and back["assignee_id"] is None


def test_two_curators_demoting_each_other_at_once_leave_one(
    client: TestClient, curator: Account
) -> None:
    """Membership changes of a project are serialised: of two concurrent demotions of the only
    two curators one wins, the other is a 409 (on PostgreSQL too: the project row is locked)."""
    state = client.app.state  # type: ignore[attr-defined]
    other = make_account(state.db, state.settings, Role.curator)
    pid = int(new_project(client, curator, team=False)["id"])  # type: ignore[arg-type]
    add_member(client, curator, pid, other, "curator")
    url = f"{API}/projects/{pid}/members"

    def demote(who: Account, target: Account, codes: list[int]) -> None:
        body = {"user": target.name, "role": "annotator"}
        codes.append(client.post(url, json=body, headers=who.headers).status_code)

    for _ in range(3):
        codes: list[int] = []
        pairs = [(curator, other, codes), (other, curator, codes)]
        threads = [threading.Thread(target=demote, args=p) for p in pairs]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        roles = {m["user"]: m["role"] for m in client.get(url, headers=curator.headers).json()}
        assert list(roles.values()).count("curator") == 1, (codes, roles)
        assert sorted(codes) in ([200, 403], [200, 409]), codes  # the loser is no curator now
        admin_headers = make_account(state.db, state.settings, Role.admin).headers
        for who in (curator, other):  # both curators again for the next round
            r = client.post(url, json={"user": who.name, "role": "curator"}, headers=admin_headers)
            assert r.status_code == 200


def test_a_malformed_body_is_judged_by_the_role_in_the_project(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    """Before a malformed body is reported (422), the caller is checked as the route's guard
    would: by the role in the project the path names, so a project curator who is a global
    annotator learns what is wrong, a project annotator gets 403 and an outsider 404."""
    _, sid, people = _project_with_scan(client, curator, synthetic_ply)
    bad = b'{"scanner_position": [1, 2'
    expect = {"boss": 422, "ann": 403, "outsider": 404, "admin": 422}
    for who, status in expect.items():
        headers = {**people[who].headers, "content-type": "application/json"}
        r = client.patch(f"{API}/scans/{sid}", content=bad, headers=headers)
        assert r.status_code == status, (who, r.text)
    r = client.patch(
        f"{API}/scans/abc",
        content=bad,
        headers={**people["boss"].headers, "content-type": "application/json"},
    )
    assert r.status_code in (404, 422), r.text
