"""Service lifecycle: rate loop, systemd notify, clean stop on signals."""

from __future__ import annotations

import os
import re
import signal
import socket
import threading
from pathlib import Path

import numpy as np
import pytest

from handover.keys import HEALTH, key
from handover.msgs import Health
from handover.tools.procs import ManagedProcess, handover_cmd
from handover.transport.runtime import LoopStats, Periodic, RateLoop, SystemdNotifier
from tests.helpers import wait_until


def test_rate_loop_schedule_resynchronises_instead_of_bursting() -> None:
    """The schedule's policy on numbers, no clock: on time → one period on; late by less than
    a period → the phase is kept; late by more → restart from now, no catch-up burst."""
    loop = RateLoop(100.0)  # 10 ms
    t = loop.next_tick_s
    assert loop.advance(t) == pytest.approx(t + 0.01)
    assert loop.advance(t + 0.014) == pytest.approx(t + 0.02)  # 4 ms late: phase kept
    # a 35 ms stall: the next tick is one period after now, not three overdue ticks at once
    assert loop.advance(t + 0.055) == pytest.approx(t + 0.065)
    assert loop.advance(t + 0.065) == pytest.approx(t + 0.075)


def test_rate_loop_ticks_and_counts_overruns() -> None:
    stop = threading.Event()
    loop = RateLoop(200.0)
    for i in range(40):
        assert loop.wait(stop)
        loop.begin_step()
        if i == 10:
            threading.Event().wait(0.02)  # one slow step: 4 periods long
        loop.end_step()
    assert loop.stats.ticks == 40
    # the slow step is counted; a loaded machine may add overruns of its own, never remove it
    assert loop.stats.overruns >= 1 and loop.stats.max_step_s >= 0.02
    stop.set()
    assert loop.wait(stop) is False


def test_loop_rate_is_the_mean_over_the_window_not_an_average_of_instants() -> None:
    # 30 steps 10 ms apart then one stall of 700 ms: an average of instantaneous rates
    # (the old EMA) said ~75 Hz here; the loop took 31 steps in 1 s
    stats = LoopStats()
    assert stats.close_window(0.0) == 0.0  # the first call only opens the window
    stats.ticks += 31
    assert stats.close_window(1.0) == pytest.approx(31.0)
    stats.ticks += 5
    assert stats.close_window(1.5) == pytest.approx(10.0)  # each window on its own
    assert stats.close_window(1.5) == pytest.approx(10.0)  # an empty window keeps the last


def test_rate_loop_wakes_early_without_moving_the_schedule() -> None:
    stop = threading.Event()
    wake = threading.Event()
    loop = RateLoop(0.01, wake)  # a 100 s period: only the wake can end this wait
    first_tick = loop.next_tick_s + loop.period_s
    returned: list[bool] = []
    waiter = threading.Thread(target=lambda: returned.append(loop.wait(stop)))
    waiter.start()
    wake.set()
    waiter.join(30.0)
    assert returned == [True] and loop.stats.early_wakes == 1 and not wake.is_set()
    # the next wait still aims at the tick the early one pre-empted
    assert loop.advance(first_tick - 50.0) == pytest.approx(first_tick)
    with pytest.raises(ValueError, match="rate"):
        RateLoop(0.0)


def test_systemd_notifier_sends_ready_and_watchdog(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(2.0)
    n = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "100000"})
    assert n.enabled and n.watchdog_period_s == pytest.approx(0.05)
    n.ready("hello")
    assert sock.recv(256).startswith(b"READY=1")
    n.watchdog(10.0)
    assert sock.recv(256) == b"WATCHDOG=1"
    n.watchdog(10.01)  # within half the period: no second ping
    n.watchdog(10.2)
    assert sock.recv(256) == b"WATCHDOG=1"
    sock.close()
    assert not SystemdNotifier({}).enabled
    SystemdNotifier({}).ready()  # a no-op outside systemd


def test_service_process_notifies_systemd_and_stops_cleanly_on_sigterm(
    router_endpoint: str, tmp_path: Path
) -> None:
    """SIGTERM ends the loop before another step begins: the process exits 0 (not killed),
    tells systemd STOPPING=1, and logs how it stopped. How long that takes is a figure of
    ``handover bench timing``, not a bound here."""
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(30.0)
    p = ManagedProcess(
        "planner",
        handover_cmd("run", "planner", "-e", router_endpoint),
        log_path=tmp_path / "planner.log",
        env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"},
    )
    try:
        msgs: list[bytes] = []
        while not any(m.startswith(b"READY=1") for m in msgs):
            msgs.append(sock.recv(256))
        while b"WATCHDOG=1" not in msgs:
            msgs.append(sock.recv(256))
        os.kill(p.pid, signal.SIGTERM)
        p.proc.wait(30)
        while not any(m.startswith(b"STOPPING=1") for m in msgs):
            msgs.append(sock.recv(512))
    finally:
        p.stop()
        sock.close()
    assert p.returncode() == 0, p.tail()
    stopping = next(m for m in msgs if m.startswith(b"STOPPING=1")).decode()
    assert "0 steps begun after the stop request" in stopping, stopping
    m = re.search(r"stopped after (\d+) ticks.*, ([\d.]+) loop periods after the request", stopping)
    assert m is not None and int(m.group(1)) > 0, stopping
    print(f"\nplanner stopped {float(m.group(2)):.1f} loop periods (10 ms) after SIGTERM")
    assert "0 steps begun after the stop request" in p.tail(5)


def test_router_command_serves_and_stops(tmp_path: Path) -> None:
    from handover.tools.procs import free_port, wait_for_port
    from handover.transport.bus import Bus
    from handover.transport.zenoh_config import ZenohSettings

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = ManagedProcess("router", handover_cmd("router", "-l", ep), log_path=tmp_path / "r.log")
    try:
        wait_for_port("127.0.0.1", port)
        with Bus(ZenohSettings(connect=(ep,)), "probe") as bus:
            seen: list[tuple[str, bool]] = []
            bus.watch_alive(lambda n, up: seen.append((n, up)))
            health = bus.subscribe(key(HEALTH, service="router"), Health, mode="fifo", depth=64)
            wait_until(lambda: ("router", True) in seen, 10, "router liveliness")
            # the token stays for as long as the router runs (it once vanished at once)
            assert "router" in bus.alive_services(2.0)
            assert ("router", False) not in seen
            # health like every service: this session among the connected clients
            got: list[Health] = []
            wait_until(
                lambda: (
                    bool(got.extend(r.msg for r in health.take()) or got)
                    and got[-1].gauges.get("clients", 0) >= 1
                ),
                10,
                "router health",
            )
            h = got[-1]
            assert h.service == "router" and h.status == "ok" and h.pid == p.pid
            assert h.counters["sessions_opened"] >= 1
        p.signal(signal.SIGINT)
        p.proc.wait(5)
    finally:
        p.stop()
    assert p.returncode() == 0


def _count_due(period: float, ticks: list[float]) -> int:
    p = Periodic(period)
    return sum(p.due(t) for t in ticks)


def test_periodic_keeps_its_average_on_a_faster_loop_even_a_jittery_one() -> None:
    # a 30 Hz output on a steady 100 Hz loop: 30 a second, not 25 (every fourth tick)
    assert _count_due(1 / 30, [k / 100 for k in range(1000)]) in (300, 301)
    # a 50 Hz output on a loop of 66 Hz on average whose steps take 5-25 ms
    rng = np.random.default_rng(0)
    ticks = np.cumsum(rng.uniform(0.005, 0.025, 2000))
    n = _count_due(1 / 50, list(ticks))
    assert abs(n - 50 * ticks[-1]) <= 2, (n, 50 * ticks[-1])


def test_periodic_on_a_slower_loop_is_due_every_step_and_never_bursts_after_a_stall() -> None:
    assert _count_due(0.01, [k / 20 for k in range(100)]) == 100  # 100 Hz on a 20 Hz loop
    p = Periodic(0.02)
    assert p.due(0.0) and not p.due(0.01) and p.due(0.02)
    # a 1 s stall: due once, then on schedule from there (no 50 ticks owed)
    assert p.due(1.02) and not p.due(1.03) and p.due(1.04)
    with pytest.raises(ValueError, match="period must be > 0"):
        Periodic(0.0)
