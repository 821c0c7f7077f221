"""Worker settings: process model, heartbeats and the reaper, the retrain policy.

Like the server's ``Settings`` they come from the environment (prefix ``SPHERELABEL_WORKER_``) or a
``.env`` file, are built once by the composition root (``spherelabel worker``, the benchmark, tests)
and passed down; nothing here reads the environment at import. Where the queue lives and which
database is used stay in the server's ``Settings`` (``queue_url``, ``database_url``), so the API
and every worker agree on them.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from contracts.members import DEFAULT_MEMBERS
from spherelabel.review import ReviewParams

WorkerType = Literal["process", "thread"]


class RetrainPolicy(BaseModel):
    """When the sweep starts a retrain on its own (both thresholds None = off, the default).

    Counted since the newer of the active version and the project's last train job: scans whose
    newest human label version covers at least ``verified_coverage`` of their pixels with a point
    and was saved in that time, and pixels changed by annotation events in that time.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    verified_scans: int | None = Field(default=None, ge=1, description="N newly verified scans")
    corrected_pixels: int | None = Field(default=None, ge=1, description="M corrected pixels")
    verified_coverage: float = Field(default=0.95, gt=0, le=1)
    members: list[str] = Field(
        default_factory=lambda: [str(m) for m in DEFAULT_MEMBERS],
        min_length=1,
        description="registry names of the members a policy retrain trains",
    )
    epochs: int = Field(default=20, ge=1)

    @property
    def enabled(self) -> bool:
        return self.verified_scans is not None or self.corrected_pixels is not None


class WorkerConfig(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix="SPHERELABEL_WORKER_",
        env_file=".env",
        env_file_encoding="utf-8",
        env_nested_delimiter="__",
        extra="ignore",
    )

    concurrency: int = Field(default=1, ge=1, le=64, description="tasks run at once")
    worker_type: WorkerType = Field(
        default="process", description="process: one forked process per slot; thread: threads"
    )
    device: str = Field(default="auto", description="torch device of training and inference")
    threads: int | None = Field(
        default=None,
        ge=1,
        description="CPU threads per slot (torch's and the numba kernels'); None = cores / "
        "concurrency, so slots running at once do not oversubscribe the cores",
    )
    heartbeat_s: float = Field(default=5.0, gt=0, description="how often running jobs heartbeat")
    stale_after_s: float = Field(
        default=60.0, gt=0, description="a running job without a heartbeat this long is lost"
    )
    max_attempts: int = Field(
        default=3, ge=1, description="runs of a job before a lost one is failed instead of retried"
    )
    sweep_s: float = Field(default=5.0, gt=0, description="how often the reaper sweeps")
    poll_s: float = Field(default=1.0, gt=0, description="longest wait between queue polls")
    queue_retry_max_s: float = Field(
        default=30.0,
        gt=0,
        description="a queue that does not answer at start is retried with doubling waits up "
        "to this long between tries, until it answers or the worker is stopped",
    )
    progress_every_s: float = Field(
        default=0.5, ge=0, description="least time between progress writes of a job"
    )
    retrain: RetrainPolicy = RetrainPolicy()
    review: ReviewParams = ReviewParams()
    review_overlap: float = Field(
        default=0.5, gt=0, le=1, description="a region this much inside a kept item is not raised"
    )

    def slot_threads(self, cores: int) -> int:
        return self.threads or max(1, cores // self.concurrency)
