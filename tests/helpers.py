"""Test helpers importable from any test module."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from handover.k4abt import NUM_JOINTS
from handover.msgs import Body, BodyFrame

__all__ = ["make_frame", "wait_until"]


def wait_until(pred: Callable[[], bool], timeout_s: float = 10.0, what: str = "condition") -> None:
    ev = threading.Event()
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        ev.wait(0.02)


def make_frame(seq: int = 0, sensor_id: str = "top", seed: int = 0, t_ns: int | None = None,
               body: bool = True) -> BodyFrame:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(NUM_JOINTS, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    t = time.time_ns() if t_ns is None else t_ns
    return BodyFrame(
        sensor_id=sensor_id, seq=seq, sensor_time_ns=t, host_time_ns=t,
        bodies_in_view=1 if body else 0,
        body=Body(body_id=1, position_in_camera_m=rng.uniform(-1.5, 1.5, (NUM_JOINTS, 3)),
                  orientation_in_camera_wxyz=q, confidence=rng.integers(0, 4, NUM_JOINTS))
        if body else None,
    )
