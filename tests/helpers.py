"""Test helpers importable from any test module."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from handover.k4abt import NUM_JOINTS
from handover.msgs import Body, BodyFrame
from handover.planning.strategy import PlannerParams
from handover.transport.bus import Bus

__all__ = ["BusFactory", "make_frame", "sync_link", "wait_until"]

#: The ``bus_factory`` fixture: a name → a Bus on the test router, closed after the test.
BusFactory = Callable[[str], Bus]


#: The default scenario's box (45 cm between the grippers, 25 cm high): planner tests give
#: it, as a real cell's settings do (a simulated planner takes its scenario's).
TEST_BOX_M = {"l_h_m": 0.45, "l_v_m": 0.25}


def planner_params(**kw: object) -> PlannerParams:
    """``PlannerParams`` with the test box and ``kw``."""
    return PlannerParams.model_validate(TEST_BOX_M | kw)


def wait_until(pred: Callable[[], bool], timeout_s: float = 10.0, what: str = "condition") -> None:
    ev = threading.Event()
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        ev.wait(0.02)


def make_frame(
    seq: int = 0, sensor_id: str = "top", seed: int = 0, t_ns: int | None = None, body: bool = True
) -> BodyFrame:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(NUM_JOINTS, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    t = time.time_ns() if t_ns is None else t_ns
    return BodyFrame(
        sensor_id=sensor_id,
        seq=seq,
        sensor_time_ns=t,
        host_time_ns=t,
        bodies_in_view=1 if body else 0,
        body=Body(
            body_id=1,
            position_in_camera_m=rng.uniform(-1.5, 1.5, (NUM_JOINTS, 3)),
            orientation_in_camera_wxyz=q,
            confidence=rng.integers(0, 4, NUM_JOINTS),
        )
        if body
        else None,
    )


BARRIER_SEQ = 2**40


def sync_link(pub, inbox, sensor_id: str = "top") -> None:  # type: ignore[no-untyped-def]
    """Wait until ``pub`` reaches ``inbox``, then drain: everything taken later is new.

    Probes are re-sent until one arrives; then a barrier frame is sent, and the inbox is drained
    up to and including it. Samples from one publisher arrive in order, so nothing that was
    in flight before the barrier can show up afterwards.
    """
    got: list[int] = []
    wait_until(
        lambda: (
            pub.put(make_frame(0, sensor_id)),
            got.extend(r.msg.seq for r in inbox.take()),
            bool(got),
        )[2],
        what="link up",
    )
    pub.put(make_frame(BARRIER_SEQ, sensor_id))
    seen = [False]

    def drained() -> bool:
        for r in inbox.take():
            if r.msg.seq == BARRIER_SEQ:
                seen[0] = True
        return seen[0]

    wait_until(drained, what="barrier")
