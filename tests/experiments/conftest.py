"""Fixtures of the lab's tests: one torch thread (the ensemble runs in-process)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)
