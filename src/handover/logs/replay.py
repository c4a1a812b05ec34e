"""Republish a log with its original timing (or scaled, or as fast as possible)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from handover.logs.mcap_io import ReadReport, iter_log
from handover.logs.well_known import MESSAGE_ENCODING_MSGPACK

__all__ = ["ReplayStats", "replay"]

log = logging.getLogger(__name__)


@dataclass
class ReplayStats:
    published: int = 0
    skipped: int = 0
    loops: int = 0
    truncated: bool = False


def replay(
    session: zenoh.Session,
    path: Path,
    *,
    rate: float | None = 1.0,
    keys: Sequence[str] | None = None,
    loop: bool = False,
    stop: threading.Event | None = None,
) -> ReplayStats:
    """``rate=None`` publishes as fast as possible (and then never drops)."""
    if rate is not None and not rate > 0:
        raise ValueError(f"--rate must be > 0, got {rate}")
    stop = stop or threading.Event()
    stats = ReplayStats()
    pubs: dict[str, zenoh.Publisher] = {}
    congestion = zenoh.CongestionControl.BLOCK if rate is None else zenoh.CongestionControl.DROP
    try:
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
                    due = t0_wall + (rec.log_ns - t0_log) / 1e9 / rate
                    delay = due - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        break
                pub = pubs.get(rec.key)
                if pub is None:
                    pub = pubs[rec.key] = session.declare_publisher(
                        rec.key, congestion_control=congestion, express=True
                    )
                pub.put(rec.data)
                stats.published += 1
            stats.truncated = stats.truncated or report.truncated
            stats.loops += 1
            if not loop:
                break
    finally:
        for p in pubs.values():
            p.undeclare()
    return stats
