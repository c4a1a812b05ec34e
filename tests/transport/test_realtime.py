"""SCHED_FIFO for a service's threads: the checks, every thread, and the unprivileged path
that the systemd units' ``LimitRTPRIO=`` opens."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handover.cli.common import register_services
from handover.config import ConfigError, load_settings
from handover.tools.procs import ManagedProcess, handover_cmd
from handover.transport.realtime import (
    MAX_PRIORITY,
    RECOMMENDED_PRIORITIES,
    RealtimeError,
    apply_realtime_priority,
    thread_policies,
)

REPO = Path(__file__).resolve().parents[2]
register_services()

# Run in a child, never in the test process: SCHED_FIFO there would outrank the rest.
_CHILD = """
import os, sys, threading
from handover.transport.realtime import RealtimeError, apply_realtime_priority, thread_policies
ev = threading.Event()
before = threading.Thread(target=ev.wait); before.start()
try:
    n = apply_realtime_priority(int(sys.argv[1]))
except RealtimeError as exc:
    print("ERROR", exc); ev.set(); sys.exit(3)
after = threading.Thread(target=ev.wait); after.start()
pol = thread_policies()
ev.set()
print(n, len(pol), sorted(set(pol.values())))
"""


def _fifo_allowed() -> bool:
    try:
        subprocess.run(
            [sys.executable, "-c", _CHILD, "1"], check=True, capture_output=True, timeout=60
        )
    except subprocess.CalledProcessError:
        return False
    return True


needs_fifo = pytest.mark.skipif(
    not hasattr(os, "sched_setscheduler") or not _fifo_allowed(),
    reason="this host does not allow SCHED_FIFO (not root, no RLIMIT_RTPRIO)",
)


def test_zero_changes_nothing_and_bad_priorities_name_the_range() -> None:
    assert apply_realtime_priority(0) == 0
    for bad in (-1, MAX_PRIORITY + 1, 99):
        with pytest.raises(
            RealtimeError, match=rf"0 \(ordinary scheduling\) or 1 to {MAX_PRIORITY}"
        ):
            apply_realtime_priority(bad)


def test_a_settings_file_is_checked_for_the_range() -> None:
    with pytest.raises(ConfigError, match="realtime_priority"):
        load_settings("fusion", [f"realtime_priority={MAX_PRIORITY + 1}"])
    s, _ = load_settings("fusion", ["realtime_priority=30"])
    assert s.realtime_priority == 30


@pytest.mark.parametrize("name", ["kinect_top", "kinect_bottom", "fusion", "planner", "arm_ctrl"])
def test_a_real_cell_runs_its_control_path_at_the_recommended_priorities(name: str) -> None:
    real, _ = load_settings(REPO / "services" / name / "real.toml")
    sim, _ = load_settings(REPO / "services" / name / "config.toml")
    assert real.realtime_priority == RECOMMENDED_PRIORITIES[name]
    assert sim.realtime_priority == 0  # a laptop or CI runs the simulation unprivileged


def test_the_units_grant_what_the_settings_ask_for() -> None:
    unit = (REPO / "deploy/systemd/handover@.service").read_text()
    limit = int(unit.split("LimitRTPRIO=")[1].split()[0])
    assert limit >= max(RECOMMENDED_PRIORITIES.values())
    router = (REPO / "deploy/systemd/handover-router.service").read_text()
    assert f"--realtime-priority {RECOMMENDED_PRIORITIES['router']}" in router
    assert int(router.split("LimitRTPRIO=")[1].split()[0]) >= RECOMMENDED_PRIORITIES["router"]


@needs_fifo
def test_every_thread_is_set_and_a_later_thread_inherits() -> None:
    r = subprocess.run(
        [sys.executable, "-c", _CHILD, "7"], check=True, capture_output=True, text=True, timeout=60
    )
    n, total, policies = r.stdout.split(maxsplit=2)
    assert int(n) >= 2  # the main thread and the one started before
    assert int(total) == int(n) + 1  # ...and the one started after
    assert policies.strip() == f"[({os.SCHED_FIFO}, 7)]"


def _without_sys_nice(rtprio_limit: int) -> subprocess.CompletedProcess[str]:
    """The child with RLIMIT_RTPRIO = ``rtprio_limit`` and no CAP_SYS_NICE: what a systemd
    service with ``LimitRTPRIO=`` and an empty ``CapabilityBoundingSet=`` gets."""
    return subprocess.run(
        [
            "prlimit", f"--rtprio={rtprio_limit}",
            "setpriv", "--bounding-set=-sys_nice",
            sys.executable, "-c", _CHILD, "7",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )  # fmt: skip


needs_setpriv = pytest.mark.skipif(
    not (shutil.which("prlimit") and shutil.which("setpriv")),
    reason="needs util-linux's prlimit and setpriv",
)


@needs_setpriv
def test_without_the_privilege_it_says_what_to_grant() -> None:
    denied = _without_sys_nice(0)  # lowering a limit needs no privilege
    if denied.returncode != 3 and "setpriv" in denied.stderr:
        pytest.skip(f"cannot drop CAP_SYS_NICE here: {denied.stderr.strip()}")
    assert denied.returncode == 3, denied.stdout + denied.stderr
    assert "RLIMIT_RTPRIO is 0" in denied.stdout and "LimitRTPRIO=7" in denied.stdout
    assert "realtime_priority = 0" in denied.stdout


@needs_setpriv
def test_an_rtprio_limit_is_enough_without_the_privilege() -> None:
    allowed = _without_sys_nice(10)  # what systemd's LimitRTPRIO= gives a service
    if "prlimit: failed" in allowed.stderr:
        pytest.skip("this host cannot raise RLIMIT_RTPRIO (no CAP_SYS_RESOURCE)")
    if allowed.returncode != 0 and "real-time budget" in allowed.stdout:
        pytest.skip("this host's cgroups give unprivileged tasks no real-time budget")
    assert allowed.returncode == 0, allowed.stdout + allowed.stderr
    assert f"[({os.SCHED_FIFO}, 7)]" in allowed.stdout


def _wait_policies(
    pid: int, want: tuple[int, int], timeout_s: float = 60.0
) -> set[tuple[int, int]]:
    """The set of (policy, priority) over the process's threads, once zenoh's threads are up."""
    deadline = time.monotonic() + timeout_s
    seen: set[tuple[int, int]] = set()
    while time.monotonic() < deadline:
        pol = thread_policies(pid)
        seen = set(pol.values())
        if len(pol) > 3 and seen == {want}:
            return seen
        time.sleep(0.2)
    return seen


@needs_fifo
def test_a_service_and_the_router_run_every_thread_at_their_priority(tmp_path: Path) -> None:
    from handover.tools.procs import free_port, wait_for_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = ManagedProcess(
        "router",
        handover_cmd("router", "-l", ep, "--realtime-priority", "6"),
        log_path=tmp_path / "router.log",
    )
    try:
        wait_for_port("127.0.0.1", port)
        planner = ManagedProcess(
            "planner",
            handover_cmd("run", "planner", "-e", ep, "--set", "realtime_priority=5"),
            log_path=tmp_path / "planner.log",
        )
        try:
            assert _wait_policies(planner.pid, (os.SCHED_FIFO, 5)) == {(os.SCHED_FIFO, 5)}, (
                planner.tail()
            )
            assert _wait_policies(router.pid, (os.SCHED_FIFO, 6)) == {(os.SCHED_FIFO, 6)}, (
                router.tail()
            )
        finally:
            planner.stop()
    finally:
        router.stop()


_YIELD_CHILD = """
import os
from handover.transport.realtime import apply_realtime_priority, yielding_priority
def now():
    return (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
seen = [now()]
with yielding_priority():
    seen.append(now())
apply_realtime_priority(7)
seen.append(now())
with yielding_priority():
    seen.append(now())
seen.append(now())
apply_realtime_priority(1)
with yielding_priority():
    seen.append(now())
print(seen)
"""


@needs_fifo
def test_yielding_drops_one_level_for_the_block_and_comes_back() -> None:
    r = subprocess.run(
        [sys.executable, "-c", _YIELD_CHILD], check=True, capture_output=True, text=True, timeout=60
    )
    o, f = os.SCHED_OTHER, os.SCHED_FIFO
    # ordinary: untouched; 7 → 6 → 7; at the lowest level there is nothing to yield to
    assert r.stdout.strip() == str([(o, 0), (o, 0), (f, 7), (f, 6), (f, 7), (f, 1)])


@needs_setpriv
def test_a_service_the_host_does_not_allow_stops_with_one_line_and_status_2() -> None:
    r = subprocess.run(
        [
            "prlimit", "--rtprio=0", "setpriv", "--bounding-set=-sys_nice",
            *handover_cmd("run", "planner", "-e", "tcp/127.0.0.1:9",
                          "--set", "realtime_priority=5"),
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )  # fmt: skip
    if "setpriv" in r.stderr and r.returncode != 2:
        pytest.skip(f"cannot drop CAP_SYS_NICE here: {r.stderr.strip()}")
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert (
        len(lines) == 1 and "planner cannot start: realtime priority 5 is not allowed" in lines[0]
    )
    assert "LimitRTPRIO=5" in lines[0]
