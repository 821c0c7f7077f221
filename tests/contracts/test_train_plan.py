"""The train plan a parent job stores and its members read back: typed, round-tripped through
JSON, tolerant of plans written before an option existed, strict about anything else."""

from __future__ import annotations

import json

import pytest
from pydantic import ValidationError

from contracts.jobs import TrainOptions, TrainPayload
from contracts.members import DEFAULT_MEMBERS, MemberName
from contracts.train import MemberPlan, ScanRef, TrainParams, TrainPlan


def _plan(payload: TrainPayload) -> TrainPlan:
    opts = payload.options
    return TrainPlan(
        stack="IRZ",
        members=[MemberPlan(name=m, seed=opts.seed + i) for i, m in enumerate(DEFAULT_MEMBERS)],
        train=[ScanRef(scan_id=3, label_version=2)],
        val=[ScanRef(scan_id=4, label_version=1)],
        params=TrainParams.from_job(payload, opts),
        options=opts.model_dump(),
    )


def test_plan_round_trips_through_the_job_row() -> None:
    payload = TrainPayload(project_id=1, epochs=7, options=TrainOptions(n_tiles=3, lr=0.01))
    stored = json.loads(json.dumps(_plan(payload).model_dump(mode="json")))  # the JSON column
    plan = TrainPlan.model_validate(stored)
    assert plan.params.epochs == 7 and plan.params.tiles.n_tiles == 3 and plan.params.lr == 0.01
    assert [m.name for m in plan.members] == list(DEFAULT_MEMBERS)
    assert plan.train[0].label_version == 2 and plan.members[0].init_sha256 is None
    assert TrainOptions.model_validate(plan.options) == payload.options


def test_a_plan_written_before_the_time_budget_still_reads() -> None:
    stored = _plan(TrainPayload(project_id=1)).model_dump(mode="json")
    del stored["params"]["time_budget_s"]
    assert TrainPlan.model_validate(stored).params.time_budget_s is None


def test_a_plan_with_an_unknown_or_missing_field_is_refused() -> None:
    stored = _plan(TrainPayload(project_id=1)).model_dump(mode="json")
    with pytest.raises(ValidationError):
        TrainPlan.model_validate({**stored, "stak": "IRZ"})
    del stored["params"]["epochs"]
    with pytest.raises(ValidationError):
        TrainPlan.model_validate(stored)


def test_default_members_are_names_a_job_may_give() -> None:
    assert set(DEFAULT_MEMBERS) <= set(MemberName.__args__)  # type: ignore[attr-defined]
    TrainOptions(member_names=list(DEFAULT_MEMBERS))
