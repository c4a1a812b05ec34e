"""Real-time scheduling (SCHED_FIFO) for the processes on the control path.

On a two-core host shared by the router, the fusion, the planner and the 1 kHz arm loop, a
message's tail latency is mostly the time its process waits for a core behind work that is
not urgent (`handover bench pipeline --realtime` measures it). Linux's SCHED_FIFO runs a
thread as soon as it is woken, ahead of every ordinary (SCHED_OTHER) thread, until it blocks.
Every service here blocks between messages or ticks (no spinning), and the kernel's RT
throttling (``sched_rt_runtime_us``, 95 % by default) keeps a runaway from locking the host.

A priority applies to *every* thread of the process: zenoh's runtime threads deliver the
samples, so setting only the main thread would leave the hop where it was. Threads created
afterwards inherit the policy of the thread that creates them.

An unprivileged process may use SCHED_FIFO up to its ``RLIMIT_RTPRIO`` (systemd:
``LimitRTPRIO=``; the units in ``deploy/systemd`` grant 40), or with ``CAP_SYS_NICE``.
"""

from __future__ import annotations

import os
import resource
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = [
    "MAX_PRIORITY",
    "RECOMMENDED_PRIORITIES",
    "RealtimeError",
    "apply_realtime_priority",
    "restore_ordinary_scheduling",
    "thread_policies",
    "yielding_priority",
]

#: The highest priority a setting may ask for: above it run the kernel's own threads
#: (watchdogs, interrupt threads), which a service must never preempt.
MAX_PRIORITY = 49

#: The priorities of a real cell (``services/*/real.toml``, the router's unit, and what
#: ``handover bench pipeline --realtime`` measures). The arm controller is above the rest:
#: its 1 kHz torque commands expire on the robot (``baxter.command_timeout_s``), a late fused
#: hand only ages. The sensors, the router, the fusion and the planner share one level: they
#: form one chain, and each step of it blocks within a few milliseconds. The recorder and the
#: simulated world are not on the control path and stay at 0 (ordinary scheduling).
RECOMMENDED_PRIORITIES: dict[str, int] = {
    "arm_ctrl": 40,
    "fusion": 30,
    "planner": 30,
    "kinect_top": 30,
    "kinect_bottom": 30,
    "router": 30,
}


class RealtimeError(RuntimeError):
    """The process may not use the requested real-time priority; the message says why and
    what to change."""


def _thread_ids(pid: int | None = None) -> list[int]:
    """Every thread of ``pid`` (default: this process; without /proc, the calling thread)."""
    task = Path(f"/proc/{pid if pid is not None else 'self'}/task")
    try:
        return sorted(int(p.name) for p in task.iterdir())
    except OSError:
        if pid is not None:
            raise
        return [0]


def _set_every_thread(policy: int, param: os.sched_param) -> int:
    """``sched_setscheduler`` on every thread of this process; how many were set."""
    done = 0
    for tid in _thread_ids():
        try:
            os.sched_setscheduler(tid, policy, param)
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        done += 1
    return done


def thread_policies(pid: int | None = None) -> dict[int, tuple[int, int]]:
    """``{thread id: (policy, priority)}`` of every thread of ``pid`` (default: this process)."""
    out: dict[int, tuple[int, int]] = {}
    for tid in _thread_ids(pid):
        try:
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
        except ProcessLookupError:
            continue  # the thread ended meanwhile
    return out


def apply_realtime_priority(priority: int) -> int:
    """Run every thread of this process under SCHED_FIFO at ``priority`` (1 to
    :data:`MAX_PRIORITY`); 0 leaves the scheduling as it is. Returns how many threads were
    set. Raises :class:`RealtimeError` when the host does not allow it."""
    if priority == 0:
        return 0
    if not 1 <= priority <= MAX_PRIORITY:
        raise RealtimeError(
            f"realtime priority must be 0 (ordinary scheduling) or 1 to {MAX_PRIORITY}, "
            f"got {priority}"
        )
    if not hasattr(os, "sched_setscheduler"):
        raise RealtimeError("realtime priority needs Linux (SCHED_FIFO); set it to 0 here")
    try:
        return _set_every_thread(os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        raise RealtimeError(
            f"realtime priority {priority} is not allowed for this process (its "
            f"RLIMIT_RTPRIO is {soft} and it lacks CAP_SYS_NICE, or its cgroup has no "
            f"real-time budget): grant it (systemd: LimitRTPRIO={priority} or more; a "
            f"shell: ulimit -r {priority}, or /etc/security/limits.d), or set "
            "realtime_priority = 0"
        ) from None


def restore_ordinary_scheduling() -> None:
    """Every thread of this process back to SCHED_OTHER (what a benchmark that raised its
    own priority does when it is done)."""
    if hasattr(os, "sched_setscheduler"):
        _set_every_thread(os.SCHED_OTHER, os.sched_param(0))


@contextmanager
def yielding_priority() -> Iterator[None]:
    """Run the block one SCHED_FIFO level below the calling thread's own, then go back: work
    that no message waits for (the fusion's calibration upkeep after it has published) then
    gives way to every thread of the chain at its level, in this process and the others. A
    thread under ordinary scheduling, or at the lowest level, runs the block as it is."""
    if not hasattr(os, "sched_getscheduler") or os.sched_getscheduler(0) != os.SCHED_FIFO:
        yield
        return
    own = os.sched_getparam(0).sched_priority
    if own <= 1:
        yield
        return
    os.sched_setparam(0, os.sched_param(own - 1))
    try:
        yield
    finally:
        os.sched_setparam(0, os.sched_param(own))
