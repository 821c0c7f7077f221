"""Login throttling and a bound on concurrent password hashes, in-process.

Failed logins are counted per user name and per client address. After ``free`` failures of a key
every further attempt waits ``base * 2**(n - free)`` seconds (capped at ``max``): an attempt inside
the wait is answered 429 with Retry-After before any password is hashed. A successful login (only
possible outside the wait) clears the user's and the address's count; a key quiet for longer than
the longest wait is forgotten. argon2 takes 64 MiB and tens of milliseconds per hash, so at most
``hash_slots`` run at once; a login waiting longer than ``hash_wait_s`` for a slot gets 503.

The counters live in the server process: with several processes (``serve --workers N``, several
machines) each keeps its own, so an attacker gets up to N times the free attempts. That bounds
guessing well enough for a labelling team's server without a table every login writes to.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from .errors import Busy, TooManyRequests
from .settings import Settings

_MAX_KEYS = 100_000  # forget the oldest keys beyond this (bounded memory under a spray)


@dataclass
class _Count:
    failures: int = 0
    blocked_until: float = 0.0
    last: float = 0.0


@dataclass(frozen=True)
class ThrottleRule:
    free: int  # failures before waits start
    base_s: float
    max_s: float

    def wait_s(self, failures: int) -> float:
        if failures < self.free:
            return 0.0
        return float(min(self.base_s * 2 ** (failures - self.free), self.max_s))


class LoginGuard:
    """Throttle state and hash slots of one server process (``app.state.login_guard``)."""

    def __init__(
        self,
        *,
        user_rule: ThrottleRule,
        address_rule: ThrottleRule,
        hash_slots: int,
        hash_wait_s: float,
        enabled: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._rules = {"user": user_rule, "address": address_rule}
        self._counts: OrderedDict[tuple[str, str], _Count] = OrderedDict()
        self._lock = threading.Lock()
        self._slots = threading.BoundedSemaphore(hash_slots)
        self._hash_wait_s = hash_wait_s
        self._enabled = enabled
        self._clock = clock

    @classmethod
    def from_settings(cls, settings: Settings) -> LoginGuard:
        return cls(
            user_rule=ThrottleRule(
                settings.login_free_failures_user,
                settings.login_backoff_base_s,
                settings.login_backoff_max_s,
            ),
            address_rule=ThrottleRule(
                settings.login_free_failures_address,
                settings.login_backoff_base_s,
                settings.login_backoff_max_s,
            ),
            hash_slots=settings.login_hash_slots,
            hash_wait_s=settings.login_hash_wait_s,
            enabled=settings.login_throttle,
        )

    def _keys(self, user: str, address: str | None) -> list[tuple[str, str]]:
        keys = [("user", user.strip().lower())]
        if address:
            keys.append(("address", address))
        return keys

    def check(self, user: str, address: str | None) -> None:
        """TooManyRequests (429, Retry-After) while the user or the address must wait."""
        if not self._enabled:
            return
        now = self._clock()
        with self._lock:
            waits = [
                c.blocked_until - now
                for k in self._keys(user, address)
                if (c := self._counts.get(k)) is not None and c.blocked_until > now
            ]
        if waits:
            raise TooManyRequests(
                "too many failed logins: wait before trying again", retry_after_s=max(waits)
            )

    def failed(self, user: str, address: str | None) -> None:
        if not self._enabled:
            return
        now = self._clock()
        with self._lock:
            for key in self._keys(user, address):
                count = self._counts.pop(key, None) or _Count()
                rule = self._rules[key[0]]
                if now - count.last > 2 * rule.max_s:  # quiet long enough: start afresh
                    count = _Count()
                count.failures += 1
                count.last = now
                count.blocked_until = now + rule.wait_s(count.failures)
                self._counts[key] = count  # most recent last
            while len(self._counts) > _MAX_KEYS:
                self._counts.popitem(last=False)

    def succeeded(self, user: str, address: str | None) -> None:
        with self._lock:
            for key in self._keys(user, address):
                self._counts.pop(key, None)

    @contextmanager
    def hash_slot(self) -> Iterator[None]:
        """Hold one of the hash slots (503 Busy when none frees up within ``hash_wait_s``)."""
        if not self._slots.acquire(timeout=self._hash_wait_s):
            raise Busy("too many logins at once; try again in a moment", retry_after_s=2)
        try:
            yield
        finally:
            self._slots.release()
