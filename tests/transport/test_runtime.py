"""Service lifecycle: rate loop, systemd notify, clean stop on signals."""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from pathlib import Path

import pytest

from handover.tools.procs import ManagedProcess, handover_cmd
from handover.transport.runtime import RateLoop, SystemdNotifier
from tests.helpers import wait_until


def test_rate_loop_ticks_and_counts_overruns() -> None:
    stop = threading.Event()
    loop = RateLoop(200.0)
    t0 = time.monotonic()
    for i in range(40):
        assert loop.wait(stop)
        loop.begin_step()
        if i == 10:
            threading.Event().wait(0.02)  # one slow step: 4 periods long
        loop.end_step()
    elapsed = time.monotonic() - t0
    assert loop.stats.ticks == 40
    assert loop.stats.overruns == 1
    assert 0.15 < elapsed < 0.6  # ~40 ticks at 200 Hz, resynchronised after the slow one
    stop.set()
    assert loop.wait(stop) is False


def test_rate_loop_wakes_early_without_moving_the_schedule() -> None:
    stop = threading.Event()
    wake = threading.Event()
    loop = RateLoop(2.0, wake)
    threading.Timer(0.05, wake.set).start()
    t0 = time.monotonic()
    assert loop.wait(stop)
    assert time.monotonic() - t0 < 0.3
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


def test_service_process_notifies_systemd_and_stops_on_sigterm_within_a_second(
    router_endpoint: str, tmp_path: Path
) -> None:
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
        t0 = time.monotonic()
        os.kill(p.pid, signal.SIGTERM)
        p.proc.wait(5)
        took = time.monotonic() - t0
    finally:
        p.stop()
        sock.close()
    assert p.returncode() == 0, p.tail()
    assert took < 1.0, f"stopped in {took:.2f} s"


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
            wait_until(lambda: ("router", True) in seen, 10, "router liveliness")
            # the token stays for as long as the router runs (it once vanished at once)
            assert "router" in bus.alive_services(2.0)
            assert ("router", False) not in seen
        p.signal(signal.SIGINT)
        p.proc.wait(5)
    finally:
        p.stop()
    assert p.returncode() == 0
