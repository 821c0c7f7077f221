"""A worker slot's CPU threads: cores shared between the slots, for torch and for the numba
kernels alike (OpenMP threads spin while they wait, so oversubscribed slots take turns)."""

from __future__ import annotations

import threading

import numba
import torch
from huey import MemoryHuey

from workers.config import WorkerConfig
from workers.consumer import _init_slot


def test_two_slots_get_half_the_cores_each_for_torch_and_numba() -> None:
    config = WorkerConfig(concurrency=2, worker_type="thread")
    seen: dict[str, int] = {}
    before = torch.get_num_threads()

    def slot() -> None:  # numba's count is per thread: the slot's own thread sets and reads it
        _init_slot(MemoryHuey("slots"), config, consumer_pid=0)
        seen["torch"], seen["numba"] = torch.get_num_threads(), numba.get_num_threads()

    try:
        thread = threading.Thread(target=slot)
        thread.start()
        thread.join(120)
    finally:
        torch.set_num_threads(before)
    cores = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
    assert seen == {"torch": max(1, cores // 2), "numba": max(1, cores // 2)}
    assert WorkerConfig(threads=1).slot_threads(16) == 1
    assert WorkerConfig(concurrency=3).slot_threads(16) == 5
