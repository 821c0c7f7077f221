"""What a task needs from its worker: settings, database, storage, queue, device, identity.

One ``WorkerContext`` is built by the composition root (``spherelabel worker``, the benchmark,
tests) and handed to every task. Process workers are forked from the consumer, so the database
engine and the queue handle are created lazily per process (a connection must never cross a
fork); ``name`` is ``host:pid`` of the process running the task, as the jobs table records it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from server.db.session import Database
from server.settings import Settings
from server.storage import Storage

from .config import WorkerConfig
from .job_rows import worker_name

if TYPE_CHECKING:
    from huey import Huey


@dataclass
class WorkerContext:
    settings: Settings
    config: WorkerConfig
    _per_process: dict[str, Any] = field(default_factory=dict, repr=False)
    _pid: int = field(default=-1, repr=False)

    def _local(self) -> dict[str, Any]:
        if self._pid != os.getpid():  # a fresh process (or a fork): nothing is shared
            self._per_process = {}
            self._pid = os.getpid()
        return self._per_process

    @property
    def db(self) -> Database:
        local = self._local()
        if "db" not in local:
            local["db"] = Database.from_settings(self.settings)
        db: Database = local["db"]
        return db

    @property
    def storage(self) -> Storage:
        local = self._local()
        if "storage" not in local:
            local["storage"] = Storage(self.settings.data_dir)
        storage: Storage = local["storage"]
        return storage

    @property
    def huey(self) -> Huey:
        """This process's handle on the queue (for the follow-up jobs tasks enqueue)."""
        from contracts.queue import build_huey

        local = self._local()
        if "huey" not in local:
            local["huey"] = build_huey(self.settings.huey_url, poll_s=self.config.poll_s)
        huey: Huey = local["huey"]
        return huey

    @property
    def name(self) -> str:
        return worker_name()

    @property
    def device(self) -> str:
        return self.config.device

    def enqueue(self, job_id: int, *, delay_s: float = 0.0) -> None:
        from contracts.queue import enqueue

        enqueue(self.huey, job_id, delay_s=delay_s)

    def close(self) -> None:
        local = self._local()
        if "db" in local:
            local["db"].dispose()
        if "huey" in local:
            local["huey"].storage.close()
        self._per_process = {}
