"""``handover bench pipeline`` end to end, briefly: real processes, real stamps."""

from __future__ import annotations

import os

import pytest

from handover.bench import pipeline_bench
from handover.transport.realtime import thread_policies
from tests.transport.test_realtime import needs_fifo


def _check(r: dict[str, object]) -> None:
    case = r["1×"]
    assert isinstance(case, dict)
    assert case["targets_from_new_frames"] > 0.5 * case["frames_sent"]
    st = case["stages"]
    parts = ("sensor→fusion", "fusion", "fusion→planner", "planner", "planner→listener")
    for k in parts:
        assert 0.0 <= st[k]["p50_ms"] <= st[k]["max_ms"], k
    # each target's parts add to its end to end, so the medians cannot exceed it by much
    assert st["end_to_end"]["max_ms"] >= max(st[k]["p50_ms"] for k in parts)


def test_the_pipeline_is_measured_stage_by_stage() -> None:
    r = pipeline_bench.run(seconds=1.0, cases=[pipeline_bench.Case("1×", 30.0)])
    _check(r)
    assert set(r["_meta"]["priorities"].values()) == {0}


@needs_fifo
def test_realtime_runs_the_pipeline_and_gives_this_process_its_scheduling_back() -> None:
    r = pipeline_bench.run(seconds=1.0, cases=[pipeline_bench.Case("1×", 30.0)], realtime=True)
    _check(r)
    assert r["_meta"]["priorities"]["arm_ctrl"] == 40
    assert {p for p, _ in thread_policies().values()} == {os.SCHED_OTHER}


def test_realtime_refused_says_what_to_grant(monkeypatch: pytest.MonkeyPatch) -> None:
    from handover.transport import realtime

    def deny(tid: int, policy: int, param: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", deny)
    with pytest.raises(realtime.RealtimeError, match="LimitRTPRIO=30"):
        pipeline_bench.run(seconds=1.0, cases=[pipeline_bench.Case("1×", 30.0)], realtime=True)
