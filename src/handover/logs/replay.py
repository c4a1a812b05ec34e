"""Republish a log with its original timing (or scaled, or as fast as possible).

Every publisher is declared reliable before the first message. ``rate=None`` (``--fast``)
publishes as fast as the network takes it with blocking congestion control, so nothing is
dropped on the way; paced replays drop on congestion like the live control path does.

Closing a session drops what is still queued towards the router, so a replay that just
returned after its last ``put`` could lose its tail (1132-1291 of 1291 messages were seen on a
loaded machine). At the end, a replay given ``confirm_with`` (a second session on the same
router) sends a barrier sample behind the data, on the same priority and congestion control,
and waits until it comes back through the router: the router then holds everything sent
before it. A replay that is itself the router (no other was there) instead stays up after its
last message until its subscribers have left, or ``linger_s`` has passed.

A transport of the replay's session that closes while messages could still be lost is counted
(``links_lost``): for a client, its link to the router before the end barrier came back (what
was queued on it is gone, though every ``put`` returned); for a replay that is the router, a
subscriber's link before the last message (zenoh closes one whose queue stayed full for
``wait_before_close``, see :mod:`handover.transport.links`). The barrier cannot see the first
case after a reconnection, so ``links_lost`` is what says the replay was not whole.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from handover.logs.mcap_io import ReadReport, iter_log, log_keys
from handover.logs.well_known import MESSAGE_ENCODING_MSGPACK
from handover.transport.links import TransportWatch

__all__ = ["BARRIER_PREFIX", "ReplayStats", "replay", "replay_offset_s"]

log = logging.getLogger(__name__)

#: Barrier keys live outside ``handover/**``, so recorders and monitors never see them.
BARRIER_PREFIX = "handover_replay"


@dataclass
class ReplayStats:
    published: int = 0
    skipped: int = 0
    loops: int = 0
    truncated: bool = False
    #: The most a paced message was sent after its due time (s): what the machine's load did.
    max_late_s: float = 0.0
    #: The end barrier came back through the router (None: no barrier was sent).
    confirmed: bool | None = None
    #: How long the start waited for a subscriber, and whether one came.
    waited_for_subscriber_s: float = 0.0
    subscriber_seen: bool = False
    #: Transports of this session that closed while messages could still be lost (see the
    #: module docstring): more than 0 means some subscriber did not get the whole log.
    links_lost: int = 0


def replay_offset_s(log_ns: int, first_log_ns: int, rate: float) -> float:
    """When a message is due, in seconds after the replay's start: the log's own spacing
    divided by ``rate``."""
    return (log_ns - first_log_ns) / 1e9 / rate


def _declare(
    session: zenoh.Session, key: str, congestion: zenoh.CongestionControl
) -> zenoh.Publisher:
    return session.declare_publisher(
        key,
        congestion_control=congestion,
        reliability=zenoh.Reliability.RELIABLE,
        express=True,
    )


def _matching(pub: zenoh.Publisher) -> bool:
    """Whether some subscriber matches ``pub``. (zenoh's stubs type ``matching_status`` as a
    bool; at runtime it is a ``MatchingStatus`` with ``.matching``.)"""
    status: object = pub.matching_status
    return bool(getattr(status, "matching", status))


def _wait_for_subscriber(
    pubs: Iterable[zenoh.Publisher], timeout_s: float, stop: threading.Event
) -> tuple[bool, float]:
    t0 = time.monotonic()
    plist = list(pubs)
    while True:
        if any(_matching(p) for p in plist):
            return True, time.monotonic() - t0
        waited = time.monotonic() - t0
        if waited >= timeout_s or stop.wait(0.02):
            return False, waited


def _barrier(
    session: zenoh.Session,
    confirm_with: zenoh.Session,
    congestion: zenoh.CongestionControl,
    timeout_s: float,
    stop: threading.Event,
) -> bool:
    """Send a sample behind everything published and wait for it to come back."""
    key = f"{BARRIER_PREFIX}/{uuid.uuid4().hex}"
    came_back = threading.Event()
    sub = confirm_with.declare_subscriber(key, lambda _s: came_back.set())
    pub = _declare(session, key, congestion)
    try:
        seen, _ = _wait_for_subscriber([pub], timeout_s, stop)
        if not seen:
            return False
        pub.put(b"end")
        deadline = time.monotonic() + timeout_s
        while not came_back.is_set() and time.monotonic() < deadline and not stop.is_set():
            came_back.wait(0.05)
        return came_back.is_set()
    finally:
        pub.undeclare()
        sub.undeclare()


def _linger(pubs: Iterable[zenoh.Publisher], linger_s: float, stop: threading.Event) -> bool:
    """Keep a router replay up until nobody subscribes to what it published (True), or
    linger_s has passed with subscribers still there (False: closing may drop their tail)."""
    plist = list(pubs)
    deadline = time.monotonic() + linger_s
    while not stop.is_set():
        if not any(_matching(p) for p in plist):
            return True
        if time.monotonic() >= deadline:
            return False
        stop.wait(0.05)
    return True


def replay(
    session: zenoh.Session,
    path: Path,
    *,
    rate: float | None = 1.0,
    keys: Sequence[str] | None = None,
    loop: bool = False,
    stop: threading.Event | None = None,
    wait_subscriber_s: float = 0.0,
    confirm_with: zenoh.Session | None = None,
    confirm_timeout_s: float = 30.0,
    is_router: bool = False,
    linger_s: float = 30.0,
) -> ReplayStats:
    """``rate=None`` publishes as fast as possible and never drops (blocking congestion).

    ``wait_subscriber_s``: first wait up to this long for a subscriber to any of the log's
    keys. ``confirm_with``: a second session on the same router, for the end barrier (see the
    module docstring). ``is_router``: this session is the router; linger for subscribers.
    """
    if rate is not None and not rate > 0:
        raise ValueError(f"--rate must be > 0, got {rate}")
    stop = stop or threading.Event()
    stats = ReplayStats()
    congestion = zenoh.CongestionControl.BLOCK if rate is None else zenoh.CongestionControl.DROP
    # Publishers first, for every key the log has, so a subscriber can be waited for and no
    # message is sent on a publisher the network has not heard of yet.
    pubs: dict[str, zenoh.Publisher] = {
        k: _declare(session, k, congestion) for k in log_keys(path, keys)
    }
    watch = TransportWatch(session)
    try:
        if wait_subscriber_s > 0 and pubs:
            stats.subscriber_seen, stats.waited_for_subscriber_s = _wait_for_subscriber(
                pubs.values(), wait_subscriber_s, stop
            )
            if not stats.subscriber_seen:
                log.warning(
                    "replay: no subscriber to %s after %.1f s; replaying anyway",
                    ", ".join(sorted(pubs)),
                    wait_subscriber_s,
                )
        while not stop.is_set():
            report = ReadReport()
            t0_log: int | None = None
            t0_wall = time.monotonic()
            for rec in iter_log(path, keys, report):
                if stop.is_set():
                    break
                if rec.message_encoding != MESSAGE_ENCODING_MSGPACK:
                    stats.skipped += 1  # exported JSON logs are for viewers, not the wire
                    continue
                if t0_log is None:
                    t0_log = rec.log_ns
                if rate is not None:
                    due = t0_wall + replay_offset_s(rec.log_ns, t0_log, rate)
                    delay = due - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        break
                    stats.max_late_s = max(stats.max_late_s, time.monotonic() - due)
                pub = pubs.get(rec.key)
                if pub is None:  # a torn log's key that its first pass did not list
                    pub = pubs[rec.key] = _declare(session, rec.key, congestion)
                pub.put(rec.data)
                stats.published += 1
            stats.truncated = stats.truncated or report.truncated
            stats.loops += 1
            if not loop:
                break
        if is_router:
            stats.links_lost = watch.closed  # subscribers leaving from here on got it all
        if confirm_with is not None and not stop.is_set():
            stats.confirmed = _barrier(session, confirm_with, congestion, confirm_timeout_s, stop)
            if not stats.confirmed:
                log.warning(
                    "replay: the router did not confirm the end within %.0f s: the last "
                    "messages may not have reached it",
                    confirm_timeout_s,
                )
        if not is_router:
            stats.links_lost = watch.closed
        if stats.links_lost:
            log.error(
                "replay: %d of this session's links closed while messages were in flight "
                "(%s): what was queued on them is lost",
                stats.links_lost,
                "subscribers' links, before the last message"
                if is_router
                else "the link to the router, before the end was confirmed",
            )
        if is_router and not _linger(pubs.values(), linger_s, stop):
            log.warning(
                "replay: subscribers still there %.0f s after the last message; closing may "
                "drop what they have not received yet (--linger)",
                linger_s,
            )
    finally:
        watch.close()
        for p in pubs.values():
            p.undeclare()
    return stats
