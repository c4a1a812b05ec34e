"""``handover viz``: the Foxglove WebSocket server, fed from the zenoh bus or from a log.

Live, it is a zenoh client like ``handover monitor``: it subscribes to the sensors' bodies,
the fused hands, the arm state, the planner status, the base state and the calibration (which
it also queries from the fusion, until it has one), and sends what :mod:`handover.viz.scene`
makes of them at up to ``scene_hz``. From a log it re-logs the messages in the log's own time
(scaled by ``rate``), on the same channels.

The server speaks the ``foxglove.sdk.v1`` subprotocol of foxglove-sdk with the ``time``
capability (the viewer runs on the server's clock: now, or the log's time).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
from foxglove.websocket import Capability, ChannelView, Client, ServerListener

from handover import codec
from handover.keys import (
    ARM_STATE,
    BASE_STATE,
    FUSED_HANDS,
    FUSION_CALIBRATION,
    PLANNER_STATUS,
    SENSOR_BODY_ALL,
)
from handover.logs.mcap_io import ReadReport, iter_log
from handover.logs.registry import decode_payload
from handover.msgs import (
    ArmState,
    BaseState,
    BodyFrame,
    Calibration,
    FusedHands,
    Message,
    PlannerStatus,
)
from handover.transport.bus import Bus, Inbox, Received
from handover.viz.channels import FoxgloveChannels
from handover.viz.scene import Out, SceneBuilder

__all__ = ["LogSummary", "ServeStats", "VizServer", "scan_log", "serve_bus", "serve_log"]

log = logging.getLogger(__name__)

#: The liveliness token the view declares while it serves the bus (a monitor lists it; the
#: simulated world can wait for it, so a handover starts only once it is being watched).
ALIVE_NAME = "viz"
#: After a viewer's first subscription, how long a log waits before it starts.
SUBSCRIBE_SETTLE_S = 0.5


@dataclass
class ServeStats:
    #: Messages sent per Foxglove topic (to the server: the SDK drops those no viewer wants).
    sent: dict[str, int] = field(default_factory=dict)
    #: What the scene left out (e.g. ``skeleton_uncalibrated``).
    left_out: dict[str, int] = field(default_factory=dict)
    #: Log messages that could not be decoded, by reason; log passes played.
    skipped: dict[str, int] = field(default_factory=dict)
    loops: int = 0


class _Listener(ServerListener):
    """The server's callbacks we use: a viewer subscribing to any channel (the others keep
    the protocol's defaults)."""

    def __init__(self) -> None:
        self.subscribed = threading.Event()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.subscribed.set()


class VizServer:
    """A foxglove-sdk WebSocket server on its own context, with our channels advertised.

    ``RuntimeError`` from foxglove-sdk when the port cannot be bound."""

    def __init__(
        self,
        host: str,
        port: int,
        name: str = "handover viz",
        skeleton_sensors: tuple[str, ...] = (),
    ) -> None:
        self.context = foxglove.Context()
        self.listener = _Listener()
        self.server = foxglove.start_server(
            name=name,
            host=host,
            port=port,
            capabilities=[Capability.Time],
            server_listener=self.listener,
            context=self.context,
        )
        self.host = host
        self.channels = FoxgloveChannels(self.context)
        # the sensors' skeletons too: a channel made later can race a viewer's subscribe
        self.channels.declare_fixed(skeleton_sensors)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.server.port}"

    def send(self, outs: list[Out]) -> None:
        self.channels.log_all(outs)

    def broadcast_time(self, ns: int) -> None:
        self.server.broadcast_time(ns)

    def new_session(self) -> None:
        """Tell the viewers to drop what they have (a log starting again)."""
        self.server.clear_session()

    def close(self) -> None:
        self.channels.close()
        self.server.stop()

    def __enter__(self) -> VizServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _CalibrationQuery:
    """Asks the fusion for its calibration every ``period_s`` until one answer arrives (the
    fusion may start after the view); runs in its own thread, since a query blocks."""

    def __init__(self, bus: Bus, stop: threading.Event, period_s: float = 2.0) -> None:
        self._bus = bus
        self._stop = stop
        self._done = threading.Event()
        self._lock = threading.Lock()
        self._got: Calibration | None = None
        self._period_s = period_s
        self._thread = threading.Thread(target=self._run, name="viz-calibration", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set() and not self._done.is_set():
            for cal in self._bus.get(FUSION_CALIBRATION, Calibration, timeout_s=1.0):
                with self._lock:
                    self._got = cal
                self._done.set()
                log.info("calibration %s from the fusion", cal.calibration_id)
                return
            self._stop.wait(self._period_s)

    def take(self) -> Calibration | None:
        with self._lock:
            got, self._got = self._got, None
        return got

    def cancel(self) -> None:
        self._done.set()

    def join(self, timeout_s: float = 3.0) -> None:
        self._thread.join(timeout_s)


def serve_bus(
    bus: Bus,
    server: VizServer,
    builder: SceneBuilder,
    stop: threading.Event,
    *,
    duration_s: float = 0.0,
) -> ServeStats:
    """Serve the live bus until ``stop`` (or ``duration_s``, if > 0)."""
    inboxes: list[Inbox[Any]] = [
        bus.subscribe(SENSOR_BODY_ALL, BodyFrame, mode="latest", depth=4, wake=False),
        bus.subscribe(FUSED_HANDS, FusedHands, mode="latest", depth=16, wake=False),
        bus.subscribe(ARM_STATE, ArmState, mode="latest", depth=1, wake=False),
        bus.subscribe(PLANNER_STATUS, PlannerStatus, mode="latest", depth=8, wake=False),
        bus.subscribe(BASE_STATE, BaseState, mode="latest", depth=1, wake=False),
        bus.subscribe(FUSION_CALIBRATION, Calibration, mode="latest", depth=1, wake=False),
    ]
    query = None if builder.calibration_fixed else _CalibrationQuery(bus, stop)
    bus.declare_alive(ALIVE_NAME)
    # Twice the scene rate: skeletons and weights are not held back more than half a frame.
    period_s = 0.5 / builder.settings.scene_hz
    t_end = time.monotonic() + duration_s if duration_s > 0 else None
    try:
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            t0 = time.monotonic()
            got: list[Received[Message]] = [r for inbox in inboxes for r in inbox.take()]
            if query is not None:
                cal = query.take()
                if cal is not None:
                    server.send(builder.feed(cal, time.time_ns()))
            got.sort(key=lambda r: r.recv_ns)
            for r in got:
                if query is not None and isinstance(r.msg, Calibration):
                    query.cancel()
                server.send(builder.feed(r.msg, r.recv_ns))
            now = time.time_ns()
            server.send(builder.tick(now))
            server.broadcast_time(now)
            stop.wait(max(0.0, period_s - (time.monotonic() - t0)))
    finally:
        if query is not None:
            query.cancel()
            query.join()
    return ServeStats(sent=dict(server.channels.sent), left_out=dict(builder.counters))


@dataclass
class LogSummary:
    messages: int = 0
    decodable: int = 0
    calibrations: int = 0
    first_ns: int = 0
    last_ns: int = 0
    keys: dict[str, int] = field(default_factory=dict)


def scan_log(path: Path) -> LogSummary:
    """What a log holds for the view (one pass, no decoding but of the calibration)."""
    from handover.logs.registry import MESSAGE_TYPES

    s = LogSummary()
    for rec in iter_log(path):
        s.messages += 1
        if rec.schema_name in MESSAGE_TYPES:
            s.decodable += 1
            s.keys[rec.key] = s.keys.get(rec.key, 0) + 1
            s.first_ns = rec.log_ns if s.first_ns == 0 else min(s.first_ns, rec.log_ns)
            s.last_ns = max(s.last_ns, rec.log_ns)
        if rec.key == FUSION_CALIBRATION:
            s.calibrations += 1
    return s


def serve_log(
    path: Path,
    server: VizServer,
    make_builder: Callable[[], SceneBuilder],
    stop: threading.Event,
    *,
    rate: float = 1.0,
    loop: bool = False,
    wait_for_viewer: bool = True,
) -> ServeStats:
    """Re-log ``path`` in its own time (``rate`` 2: twice as fast); with ``wait_for_viewer``
    the clock starts when a viewer first subscribes (what is logged before is lost)."""
    if wait_for_viewer:
        while not stop.is_set() and not server.listener.subscribed.wait(0.2):
            pass
        # A viewer subscribes channel by channel: let the rest of its requests arrive.
        stop.wait(SUBSCRIBE_SETTLE_S)
    stats = ServeStats()
    skipped: dict[str, int] = {}
    builder = make_builder()
    while not stop.is_set():
        report = ReadReport()
        wall0: float | None = None
        log0 = 0
        last_time_ns = 0
        for rec in iter_log(path, report=report):
            if stop.is_set():
                break
            try:
                msg = decode_payload(rec.schema_name, rec.message_encoding, rec.data)
            except (KeyError, codec.DecodeError) as exc:
                skipped[type(exc).__name__] = skipped.get(type(exc).__name__, 0) + 1
                continue
            if wall0 is None:
                wall0, log0 = time.monotonic(), rec.log_ns
            due = wall0 + max(0, rec.log_ns - log0) / 1e9 / rate
            delay = due - time.monotonic()
            if delay > 0 and stop.wait(delay):
                break
            server.send(builder.tick(rec.log_ns))
            server.send(builder.feed(msg, rec.log_ns))
            if rec.log_ns - last_time_ns >= 10_000_000:  # the viewer's clock at 100 Hz at most
                server.broadcast_time(rec.log_ns)
                last_time_ns = rec.log_ns
        stats.loops += 1
        for k, v in builder.counters.items():
            stats.left_out[k] = stats.left_out.get(k, 0) + v
        if report.truncated:
            log.info("%s ends without a footer: played up to the tear", path)
        if not loop or stop.is_set():
            break
        # Time starts again: viewers drop what they hold; the scene forgets its rate limits.
        server.new_session()
        builder = make_builder()
    stats.sent = dict(server.channels.sent)
    stats.skipped = skipped
    return stats
