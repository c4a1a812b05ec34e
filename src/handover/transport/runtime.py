"""Service lifecycle shared by every service: signals, rate loop, health, systemd notify.

A service is a class with ``step(now_ns)``; :func:`run_service` declares its liveliness token,
tells systemd it is ready, then calls ``step`` at the service's rate, and earlier whenever a
subscribed sample arrives (``Bus.wake``), so event-driven stages add no rate-loop latency.
SIGINT/SIGTERM stop the loop within one period (and in any case within a second).
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Protocol

from handover.keys import HEALTH, key
from handover.msgs import Health
from handover.transport.bus import Bus

__all__ = [
    "HealthReporter",
    "LoopStats",
    "Periodic",
    "RateLoop",
    "Service",
    "ServiceStartError",
    "StopReport",
    "StopRequest",
    "SystemdNotifier",
    "install_stop_signals",
    "run_service",
]

log = logging.getLogger(__name__)


class ServiceStartError(RuntimeError):
    """A service cannot start (bad hardware, missing file, contradicting settings).

    ``handover run`` prints the message as one line and exits with status 2, which the
    systemd unit does not restart (``RestartPreventExitStatus=2``): retrying cannot help.
    """


class SystemdNotifier:
    """``sd_notify`` over ``$NOTIFY_SOCKET``; a no-op when not started by systemd."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        e = os.environ if env is None else env
        addr = e.get("NOTIFY_SOCKET", "")
        self._sock: socket.socket | None = None
        self._addr = ""
        if addr:
            self._addr = "\0" + addr[1:] if addr.startswith("@") else addr
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        usec = e.get("WATCHDOG_USEC", "")
        # Ping at half the watchdog period, as sd_watchdog_enabled(3) recommends.
        self.watchdog_period_s = int(usec) / 2e6 if usec.isdigit() and int(usec) > 0 else None
        self._last_ping = 0.0

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, state: str) -> None:
        if self._sock is None:
            return
        try:
            self._sock.sendto(state.encode(), self._addr)
        except OSError as exc:
            log.warning("sd_notify(%s) failed: %s", state, exc)

    def ready(self, status: str = "") -> None:
        self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def stopping(self, status: str = "") -> None:
        self.notify("STOPPING=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self, now_s: float) -> None:
        if self.watchdog_period_s is not None and now_s - self._last_ping >= self.watchdog_period_s:
            self._last_ping = now_s
            self.notify("WATCHDOG=1")


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    #: Ticks taken early because a subscribed sample woke the loop.
    early_wakes: int = 0
    max_step_s: float = 0.0
    #: Mean achieved rate over the last window (see :meth:`close_window`): ticks over time.
    rate_hz: float = 0.0
    _window_ticks: int = field(default=0, repr=False)
    _window_start_s: float | None = field(default=None, repr=False)

    def close_window(self, now_s: float) -> float:
        """End the current window at ``now_s`` and return (and keep in ``rate_hz``) the mean
        rate over it: steps taken over the time since the previous call. The first call only
        opens the window (0 until then). A mean, not an average of instantaneous rates, so a
        loop that stalls now and then reports what it achieved."""
        if self._window_start_s is not None and now_s > self._window_start_s:
            self.rate_hz = (self.ticks - self._window_ticks) / (now_s - self._window_start_s)
        self._window_ticks, self._window_start_s = self.ticks, now_s
        return self.rate_hz


class RateLoop:
    """Wait for the next tick of a fixed rate, or earlier when ``wake`` is set.

    A step that overruns its period is counted; the schedule then restarts from now instead
    of trying to catch up with a burst of late ticks.
    """

    def __init__(self, rate_hz: float, wake: threading.Event | None = None) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self.wake = wake
        self.stats = LoopStats()
        self._next = time.monotonic()
        self._step_started = 0.0

    def begin_step(self) -> None:
        self._step_started = time.monotonic()

    def end_step(self) -> None:
        now = time.monotonic()
        dt = now - self._step_started
        self.stats.max_step_s = max(self.stats.max_step_s, dt)
        if dt > self.period_s:
            self.stats.overruns += 1

    @property
    def next_tick_s(self) -> float:
        """Monotonic time of the next scheduled tick."""
        return self._next

    def advance(self, now_s: float) -> float:
        """The schedule's policy, on its own: move to the next tick after ``now_s`` and return
        it. A loop late by a whole period or more restarts from ``now_s`` (no burst of
        catch-up ticks); one late by less keeps its phase."""
        if now_s >= self._next + self.period_s:
            self._next = now_s  # late: resynchronise rather than burst
        self._next += self.period_s
        return self._next

    def wait(self, stop: threading.Event) -> bool:
        """Block until the next tick (True) or until ``stop`` is set (False)."""
        self.advance(time.monotonic())
        while not stop.is_set():
            remaining = self._next - time.monotonic()
            if remaining <= 0:
                break
            if self.wake is not None:
                if self.wake.wait(min(remaining, 0.1)):
                    self.wake.clear()
                    # An early wake does not move the schedule: pull the tick back.
                    self._next -= self.period_s
                    self.stats.early_wakes += 1
                    break
            else:
                stop.wait(min(remaining, 0.1))
        if stop.is_set():
            return False
        if self.stats._window_start_s is None:
            self.stats.close_window(time.monotonic())  # the first window opens at the first tick
        self.stats.ticks += 1
        return True


class Periodic:
    """Something due every ``period`` on a clock the caller passes in (ns, s: any unit).

    The schedule keeps its phase (``due`` advances by whole periods), so a 30 Hz output on a
    100 Hz loop averages 30 Hz instead of falling to 25 Hz (every fourth tick, the drift of
    ``next = now + period``). A loop whose steps jitter (a loaded machine) makes a late one
    good on its next steps, so the average holds whenever the loop is faster on average; once
    more than ``max_late_periods`` behind (a stall, or a loop slower than the rate) it
    restarts from now instead of bursting to catch up.
    """

    def __init__(self, period: float, max_late_periods: float = 3.0) -> None:
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        if not max_late_periods >= 1:
            raise ValueError(f"max_late_periods must be >= 1, got {max_late_periods}")
        self.period = period
        self.max_late = max_late_periods * period
        self._next: float | None = None

    def due(self, now: float) -> bool:
        """Whether it is due at ``now``; if so the schedule moves on."""
        if self._next is None or now - self._next >= self.max_late:
            self._next = now + self.period  # first call, or too far behind: restart
            return True
        if now >= self._next:
            self._next += self.period
            return True
        return False

    @property
    def next_at(self) -> float | None:
        """When it is next due (None before the first call)."""
        return self._next

    def reset(self) -> None:
        """Due again at the next call."""
        self._next = None


class Service(Protocol):
    """What :func:`run_service` drives."""

    name: str
    rate_hz: float

    def step(self, now_ns: int) -> None: ...

    def health(self) -> tuple[str, str, dict[str, float]]:
        """``(status, detail, gauges)`` for the 1 Hz health message."""
        ...

    def close(self) -> None: ...


class StopRequest(threading.Event):
    """A stop event that remembers when it was first set (monotonic seconds), so a loop can
    say how long it took to stop after the request."""

    def __init__(self) -> None:
        super().__init__()
        self.requested_at_s: float | None = None

    def set(self) -> None:
        if self.requested_at_s is None:
            self.requested_at_s = time.monotonic()
        super().set()


def install_stop_signals(stop: threading.Event) -> None:
    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()
        log.info("signal %s: stopping", signal.Signals(signum).name)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


class HealthReporter:
    """The 1 Hz ``handover/health/<name>`` message every long-running process publishes
    (services through :func:`run_service`, the router and the recorder directly)."""

    def __init__(
        self, bus: Bus, name: str, *, simulated: Sequence[str] = (), period_s: float = 1.0
    ) -> None:
        self.name = name
        # Blocking, not dropping, on congestion: once a second, and what a monitor takes for
        # the service being alive (dropped under load, a live planner's health once went
        # quiet for 3 s while its 10 Hz status kept coming).
        self._pub = bus.publisher(key(HEALTH, service=name), Health, block=True)
        self._simulated = tuple(simulated)
        self._started_ns = time.time_ns()
        self._host = socket.gethostname()[:255]
        self._period_s = period_s
        # the schedule keeps its phase (as Periodic does): "next = now + period" lost the
        # loop's lateness at every message, 0.8 Hz on an overloaded machine
        self._schedule = Periodic(period_s, max_late_periods=1.0)
        self.published = 0

    def due(self, now_s: float) -> bool:
        """Whether a health message is due at monotonic time ``now_s``."""
        due_at = self._schedule.next_at
        return due_at is None or now_s >= due_at

    def publish(
        self,
        now_s: float,
        status: str,
        detail: str,
        counters: dict[str, int],
        gauges: dict[str, float],
        *,
        loop_rate_hz: float = 0.0,
        loop_overruns: int = 0,
    ) -> Health:
        self._schedule.due(now_s)  # moves the schedule on: its next tick is the next due
        msg = Health(
            service=self.name,
            host=self._host,
            pid=os.getpid(),
            started_ns=self._started_ns,
            stamp_ns=time.time_ns(),
            status=status,
            detail=detail[:500],
            counters={k: int(v) for k, v in counters.items()},
            loop_rate_hz=round(max(loop_rate_hz, 0.0), 3),
            loop_overruns=loop_overruns,
            gauges={k: float(v) for k, v in gauges.items()},
            simulated=self._simulated,
        )
        self._pub.put(msg)
        self.published += 1
        return msg


@dataclass(frozen=True, slots=True)
class StopReport:
    """How a loop ended: what it did after the stop request, and how long that took."""

    ticks: int
    #: Steps begun after the request (0: the loop checks before every step).
    steps_after_request: int
    #: Loop periods from the request to the end of the loop (None: the request time is
    #: unknown, ``stop`` was a plain event).
    periods_to_stop: float | None

    def describe(self) -> str:
        tail = (
            f", {self.periods_to_stop:.1f} loop periods after the request"
            if self.periods_to_stop is not None
            else ""
        )
        return (
            f"stopped after {self.ticks} ticks; {self.steps_after_request} steps begun after "
            f"the stop request{tail}"
        )


def run_service(
    service: Service,
    bus: Bus,
    stop: threading.Event,
    *,
    notifier: SystemdNotifier | None = None,
    on_tick: Callable[[], None] | None = None,
    simulated: Sequence[str] = (),
) -> LoopStats:
    """Drive ``service`` until ``stop`` is set; returns the loop statistics.

    ``simulated`` names the simulated parts the service runs (e.g. ``["source sim"]``): they
    are announced in its liveliness token, every health message and the log. On the way out
    the service logs (and tells systemd) how it stopped: see :class:`StopReport`.
    """
    notifier = notifier or SystemdNotifier()
    sim_parts = tuple(simulated)
    health = HealthReporter(bus, service.name, simulated=sim_parts)
    bus.declare_alive(service.name, simulated=bool(sim_parts))
    if sim_parts:
        log.warning("%s: SIMULATED (%s)", service.name, ", ".join(sim_parts))
    loop = RateLoop(service.rate_hz, bus.wake)
    notifier.ready(f"{service.name} running at {service.rate_hz:g} Hz")
    log.info("%s: running at %g Hz", service.name, service.rate_hz)
    after_request = 0
    try:
        while loop.wait(stop):
            if stop.is_set():
                after_request += 1
            loop.begin_step()
            service.step(time.time_ns())
            loop.end_step()
            if on_tick is not None:
                on_tick()
            mono = time.monotonic()
            notifier.watchdog(mono)
            if health.due(mono):
                status, detail, gauges = service.health()
                counters = dict(bus.counters)
                counters["loop_overruns"] = loop.stats.overruns
                # steps taken: two healths give the loop's mean rate over any span
                counters["loop_ticks"] = loop.stats.ticks
                health.publish(
                    mono,
                    status,
                    detail,
                    counters,
                    gauges,
                    loop_rate_hz=loop.stats.close_window(mono),
                    loop_overruns=loop.stats.overruns,
                )
    finally:
        requested = getattr(stop, "requested_at_s", None)
        report = StopReport(
            ticks=loop.stats.ticks,
            steps_after_request=after_request,
            periods_to_stop=(time.monotonic() - requested) / loop.period_s
            if requested is not None
            else None,
        )
        notifier.stopping(report.describe())
        service.close()
        if stop.is_set():
            log.info("%s: %s", service.name, report.describe())
    return loop.stats
