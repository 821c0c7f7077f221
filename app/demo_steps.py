"""The demo's steps through the REST API, each skipped when its result already exists.

``DemoClient`` logs in as the demo user and drives the running server and worker exactly as a
batch user would: create the project (with its annotation guideline), import the scans (the worker
ingests them: projection, features, maps), save seed labels on each synthetic scan, then the
first model version: import the shipped checkpoint and promote it (the promotion queues the
predict jobs that build the review queue), or queue a train job (members on the worker; its join
promotes the version and queues the predict jobs); every job is followed with a progress bar. A
second run finds the project, the scans, the seeds and the model version and does nothing.
"""

from __future__ import annotations

import io
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from client import Client, ClientError, NotFound, Refused, RetryPolicy
from spherelabel.errors import SphereLabelError
from spherelabel.progress import cli_bar

from .demo_seeds import seed_mask, seeded_pixels

if TYPE_CHECKING:
    from .demo import DemoSettings

T = TypeVar("T")
FINISHED = {"succeeded", "failed", "cancelled"}
POLL_S = 0.5


class DemoError(SphereLabelError):
    """A demo step failed (a job failed, the server refused a request)."""


def _bar_enabled() -> bool:
    return sys.stderr.isatty()


class DemoClient:
    """The API at ``base`` (…/api/v1) as the demo user, through ``client.Client``."""

    def __init__(self, base: str, user: str, password: str, *, wait_s: float = 120.0) -> None:
        self.api = Client(base, "", policy=RetryPolicy(attempts=3, backoff_s=0.2))
        deadline = time.monotonic() + wait_s
        while True:
            try:
                self.api.health()
                break
            except ClientError:  # not up yet (no answer, or 503 while it starts)
                pass
            if time.monotonic() > deadline:
                raise DemoError(f"the server at {base} did not come up in {wait_s:.0f} s")
            time.sleep(0.3)
        self._call(lambda: self.api.login(user, password), "log in")

    @property
    def token(self) -> str:
        return self.api.token or ""

    def close(self) -> None:
        self.api.close()

    @staticmethod
    def _call(fn: Callable[[], T], what: str) -> T:
        try:
            return fn()
        except ClientError as exc:
            raise DemoError(f"could not {what}: {exc}") from None

    def get(self, path: str, **params: Any) -> Any:
        return self._call(lambda: self.api.get_json(path, **params), f"GET {path}")

    def post(self, path: str, body: dict[str, Any]) -> Any:
        return self._call(lambda: self.api.post_json(path, body), f"POST {path}")

    def array(self, path: str) -> np.ndarray:
        reply = self._call(lambda: self.api.request("GET", path), f"GET {path}")
        return np.load(io.BytesIO(reply.content), allow_pickle=False)

    # -- project and scans ----------------------------------------------------------------------
    def ensure_project(self, settings: DemoSettings, guideline: str) -> int:
        """The demo project's id (created once; its guideline set when the server has the route)."""
        projects = {p["name"]: p["id"] for p in self.get("/projects")}
        if settings.project in projects:
            pid = int(projects[settings.project])
        else:
            made = self.post(
                "/projects",
                {
                    "name": settings.project,
                    "description": "SphereLabel demo: synthetic mangrove scans",
                    "schema_name": "mangrove3d",
                    "grid": {"step_v_deg": settings.step_deg, "step_h_deg": settings.step_deg},
                    "stacks": list(settings.stacks),
                },
            )
            pid = int(made["id"])
        path = f"/projects/{pid}/guideline"
        try:
            current = self.api.get_json(path)
        except NotFound:
            return pid
        if not current["markdown"].strip():
            self._call(lambda: self.api.request("PUT", path, json={"markdown": guideline}),
                       "set the guideline")  # fmt: skip
        return pid  # a curator's guideline is kept; a server without guidelines is fine too

    def import_scans(self, pid: int, files: list[Path]) -> None:
        """Register every file of the import folder that is not a scan of the project yet."""
        known = {s["name"] for s in self.get(f"/projects/{pid}/scans")}
        for path in files:
            if path.stem not in known:
                self.post(
                    f"/projects/{pid}/scans/import",
                    # the ground truth stays a layer: the annotators start from seeds
                    {"path": path.name, "name": path.stem, "import_labels": False},
                )

    def scans(self, pid: int) -> list[dict[str, Any]]:
        return list(self.get(f"/projects/{pid}/scans"))

    # -- jobs -----------------------------------------------------------------------------------
    def follow(self, desc: str, jobs: Callable[[], list[dict[str, Any]]]) -> list[dict[str, Any]]:
        """Poll ``jobs()`` until all are finished, with a bar of their mean progress."""
        with cli_bar(desc, enabled=_bar_enabled()) as bar:
            while True:
                rows = jobs()
                if rows:
                    done = sum(1.0 if j["status"] in FINISHED else j["progress"] for j in rows)
                    running = [j for j in rows if j["status"] == "running"]
                    note = running[0]["message"] if running else rows[0]["message"]
                    bar(done / len(rows), f"{len(rows)} job(s): {note}"[:60])
                    if all(j["status"] in FINISHED for j in rows):
                        break
                time.sleep(POLL_S)
        failed = [j for j in rows if j["status"] != "succeeded"]
        if failed:
            j = failed[0]
            raise DemoError(f"{j['type']} job {j['id']} {j['status']}: {j['message']}")
        return rows

    def wait_ingest(self, pid: int) -> list[dict[str, Any]]:
        """Wait for the ingest of every scan; the project's scans, all ready."""
        self.follow(
            "ingest scans (features, maps)",
            lambda: [j for j in self.get("/jobs", project_id=pid, type="ingest", limit=1000)],
        )
        scans = self.scans(pid)
        bad = [s for s in scans if s["status"] != "ready"]
        if bad:
            raise DemoError(f"scan {bad[0]['name']} is {bad[0]['status']}: {bad[0].get('error')}")
        return scans

    # -- labels ---------------------------------------------------------------------------------
    def seed(self, scans: list[dict[str, Any]], settings: DemoSettings, void_id: int) -> int:
        """Save seed labels (label version 1) on every scan with a ground truth and no labels yet.

        Returns the number of scans seeded now (0 on a second run).
        """
        todo = [
            s
            for s in scans
            if s["head_version"] == 0
            and self.get(f"/scans/{s['id']}")["stats"].get("ingest", {}).get("has_ground_truth")
        ]
        with cli_bar("seed labels", enabled=_bar_enabled()) as bar:
            for k, s in enumerate(todo):
                base = f"/scans/{s['id']}/layers"
                truth = self.array(f"{base}/ground_truth.npy").astype(np.uint8)
                void = self.array(f"{base}/density.npy") == 0
                mask = seed_mask(
                    truth, void, void_id=void_id, name=s["name"],
                    patches=settings.seed_patches, side=settings.seed_side,
                )  # fmt: skip
                message = (
                    f"demo seed: {seeded_pixels(mask, void)} pixels "
                    f"({settings.seed_patches} patches per class)"
                )
                save = partial(self.api.save_labels, s["id"], mask, base=0, source="seed",
                               message=message)  # fmt: skip
                self._call(save, f"save the seed labels of {s['name']}")
                bar((k + 1) / len(todo), s["name"])
        return len(todo)

    # -- the ensemble ---------------------------------------------------------------------------
    def from_checkpoint(self, pid: int, files: list[Path]) -> tuple[dict[str, Any] | None, str]:
        """The first model version from member checkpoint ``files``: imported unless the project
        has a version, promoted unless one is active, its predictions followed. Returns (the
        active version, "") or, when the server refuses the files for this project, (None, why).
        """
        versions = self.get(f"/projects/{pid}/models")
        if not any(v["status"] == "active" for v in versions):
            if not versions:
                if not files:
                    return None, "no checkpoint files"
                try:
                    made = self.api.import_model(pid, files, name="demo checkpoint")
                except Refused as exc:  # another grid or classes than the checkpoint's
                    return None, str(exc)
                except ClientError as exc:
                    raise DemoError(f"could not import the demo checkpoint: {exc}") from None
                versions = [made.model_dump(mode="json")]
            newest = int(versions[0]["id"])  # an import interrupted before its promotion
            self._call(lambda: self.api.promote(newest), "promote the demo checkpoint")
        self._finish_predictions(pid)
        active = [m for m in self.get(f"/projects/{pid}/models") if m["status"] == "active"]
        return dict(active[0]), ""

    def train(self, pid: int, settings: DemoSettings) -> dict[str, Any]:
        """The first model version: queue a train job unless one exists; follow it and the
        predict job its join queues. Returns the active model version."""
        active = [m for m in self.get(f"/projects/{pid}/models") if m["status"] == "active"]
        trains = self.get("/jobs", project_id=pid, type="train", limit=1000)
        parents = [j for j in trains if "parent_job_id" not in j["payload"]]
        live = [j for j in parents if j["status"] not in FINISHED]
        if not active and not live:
            job = self.post(
                "/jobs",
                {
                    "type": "train",
                    "payload": {
                        "project_id": pid,
                        "members": len(settings.members),
                        "epochs": settings.epochs,
                        "options": {
                            "member_names": list(settings.members),
                            "stack": settings.train_stack,
                            "promote": "always",
                            "refresh": True,
                        },
                    },
                },
            )
            live = [job]
        if live:
            parent_id = int(live[0]["id"])

            def family() -> list[dict[str, Any]]:
                rows = self.get("/jobs", project_id=pid, type="train", limit=1000)
                return [
                    j
                    for j in rows
                    if j["id"] == parent_id or j["payload"].get("parent_job_id") == parent_id
                ]

            self.follow(f"train {len(settings.members)} members ({settings.epochs} epochs)", family)
            parent = self.get(f"/jobs/{parent_id}")
            result = parent["result"] or {}
            ids = result.get("predict_job_ids") or [result.get("predict_job_id")]
            ids = [int(i) for i in ids if i is not None]  # the refresh: jobs of <= 5 scans each
            if ids:
                self.follow("predict + review queue", lambda: [self.get(f"/jobs/{i}") for i in ids])
        self._finish_predictions(pid)
        active = [m for m in self.get(f"/projects/{pid}/models") if m["status"] == "active"]
        if not active:
            raise DemoError("training ended without an active model version")
        return dict(active[0])

    def _finish_predictions(self, pid: int) -> None:
        """Wait for the project's predict jobs still queued or running (a promotion's, or those
        of a first run interrupted after training)."""
        rows = self.get("/jobs", project_id=pid, type="predict", limit=1000)
        if any(j["status"] not in FINISHED for j in rows):
            ids = [j["id"] for j in rows if j["status"] not in FINISHED]
            self.follow("predict + review queue", lambda: [self.get(f"/jobs/{i}") for i in ids])

    def review_count(self, pid: int) -> int:
        return len(self.get("/review", project_id=pid, status="open", limit=1000))
