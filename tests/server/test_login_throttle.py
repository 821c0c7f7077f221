"""Login throttling (per user name and per client address, doubling waits, reset on success) and
the bound on concurrent password hashes."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import Role
from server.errors import Busy, TooManyRequests
from server.login_guard import LoginGuard, ThrottleRule
from server.services import users as users_service

from .conftest import app_settings, unique


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def guard(clock: Clock, *, free: int = 3, address_free: int = 10) -> LoginGuard:
    return LoginGuard(
        user_rule=ThrottleRule(free, 1.0, 60.0),
        address_rule=ThrottleRule(address_free, 1.0, 60.0),
        hash_slots=2,
        hash_wait_s=0.2,
        clock=clock,
    )


def test_waits_start_after_the_free_failures_and_double() -> None:
    clock = Clock()
    g = guard(clock)
    for _ in range(2):
        g.check("ana", "10.0.0.1")
        g.failed("ana", "10.0.0.1")
    g.check("ana", "10.0.0.1")  # two failures: still free
    waits = []
    for _ in range(4):
        g.failed("ana", "10.0.0.1")
        with pytest.raises(TooManyRequests) as exc:
            g.check("ana", "10.0.0.1")
        waits.append(exc.value.retry_after)
        assert exc.value.status == 429 and exc.value.headers() == {"Retry-After": str(waits[-1])}
        clock.now += waits[-1]  # after the wait the next attempt is let through
        g.check("ana", "10.0.0.1")
    assert waits == [1, 2, 4, 8]
    g.check("bob", "10.0.0.2")  # other users and addresses are not affected


def test_a_success_after_the_wait_resets_the_count() -> None:
    clock = Clock()
    g = guard(clock)
    for _ in range(5):
        g.failed("ana", "10.0.0.1")
    with pytest.raises(TooManyRequests):
        g.check("ana", "10.0.0.1")
    clock.now += 60
    g.check("ana", "10.0.0.1")
    g.succeeded("ana", "10.0.0.1")
    g.failed("ana", "10.0.0.1")
    g.check("ana", "10.0.0.1")  # one failure after the reset is free again


def test_the_address_is_throttled_across_user_names() -> None:
    clock = Clock()
    g = guard(clock, free=100, address_free=4)
    for i in range(4):
        g.failed(f"user{i}", "10.0.0.9")  # a spray over many names from one address
    with pytest.raises(TooManyRequests):
        g.check("someone-else", "10.0.0.9")
    g.check("someone-else", "10.0.0.10")


def test_hash_slots_bound_concurrent_hashes() -> None:
    g = guard(Clock())
    inside, peak, lock = 0, 0, threading.Lock()

    def hash_once() -> None:
        nonlocal inside, peak
        with g.hash_slot():
            with lock:
                inside += 1
                peak = max(peak, inside)
            time.sleep(0.05)
            with lock:
                inside -= 1

    threads = [threading.Thread(target=hash_once) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert peak == 2
    g2 = guard(Clock())
    with g2.hash_slot(), g2.hash_slot(), pytest.raises(Busy), g2.hash_slot():
        pass  # both slots held past hash_wait_s


@pytest.fixture(scope="module")
def strict_client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    folder: Path = tmp_path_factory.mktemp("throttle")
    settings = app_settings(f"sqlite:///{folder / 'test.db'}", folder).model_copy(
        update={"login_free_failures_user": 3, "login_backoff_base_s": 30.0}
    )
    with TestClient(create_app(settings)) as client:
        yield client


def test_login_answers_429_with_retry_after_then_the_right_password_waits_too(
    strict_client: TestClient,
) -> None:
    name, password = unique("victim"), "the right password"
    with strict_client.app.state.db.session_factory() as session:  # type: ignore[attr-defined]
        users_service.create_user(session, name=name, role=Role.annotator, password=password)
    wrong = {"username": name, "password": "a wrong guess"}
    statuses = [strict_client.post("/api/v1/auth/login", data=wrong).status_code for _ in range(3)]
    assert statuses == [401, 401, 401]
    r = strict_client.post("/api/v1/auth/login", data={"username": name, "password": password})
    assert r.status_code == 429, r.text
    assert 1 <= int(r.headers["retry-after"]) <= 30
    assert r.json()["code"] == "too_many_requests" and r.json()["retry_after_s"] >= 1
    # another user from the same client is not locked out by someone else's name
    other, other_pw = unique("other"), "another password"
    with strict_client.app.state.db.session_factory() as session:  # type: ignore[attr-defined]
        users_service.create_user(session, name=other, role=Role.annotator, password=other_pw)
    ok = strict_client.post("/api/v1/auth/login", data={"username": other, "password": other_pw})
    assert ok.status_code == 200, ok.text
