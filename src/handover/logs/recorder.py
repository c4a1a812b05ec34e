"""The recorder: every sample on a key expression, untouched, into an MCAP file."""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from handover.logs.mcap_io import LogWriter
from handover.msgs import Message
from handover.transport.bus import Bus, Inbox

__all__ = ["Recorder", "RecorderStats"]

log = logging.getLogger(__name__)


@dataclass
class RecorderStats:
    received: int = 0
    written: int = 0
    dropped: int = 0
    flushes: int = 0


class Recorder:
    """Subscribes FIFO (never latest-only: a log must not skip) and writes in its own thread."""

    def __init__(
        self,
        bus: Bus,
        path: Path,
        keyexpr: str = "handover/**",
        *,
        flush_interval_s: float = 0.5,
        max_queue: int = 1_000_000,
    ) -> None:
        self.path = path
        self.keyexpr = keyexpr
        self.stats = RecorderStats()
        self._wake = threading.Event()
        self._writer = LogWriter(
            path,
            flush_interval_s=flush_interval_s,
            metadata={"keyexpr": keyexpr, "host": socket.gethostname()},
        )
        self._bus = bus
        self._inbox: Inbox[Message] = bus.subscribe(
            keyexpr, None, mode="fifo", depth=max_queue, wake=False
        )
        # The inbox wakes the bus's shared event; the recorder has its own loop, so poll often.

    def drain(self) -> int:
        batch = self._inbox.take_raw()
        w = self._writer
        for s in batch:
            w.write(s.key, s.payload, s.recv_ns, s.source_ns)
        self.stats.written += len(batch)
        self.stats.received = self._inbox.received
        self.stats.dropped = self._bus.counters["inbox_full"]
        if w.maybe_flush():
            self.stats.flushes += 1
        return len(batch)

    def run(
        self,
        stop: threading.Event,
        poll_s: float = 0.02,
        on_tick: Callable[[float], None] | None = None,
    ) -> RecorderStats:
        """Drain until ``stop``; ``on_tick(monotonic_s)`` after every pass (a watchdog ping)."""
        while not stop.is_set():
            if self.drain() == 0:
                stop.wait(poll_s)
            if on_tick is not None:
                on_tick(time.monotonic())
        self.close()
        return self.stats

    def close(self) -> None:
        # Give in-flight samples a moment, then write the summary so the file is indexed.
        deadline = time.monotonic() + 0.2
        while time.monotonic() < deadline:
            if not self.drain():
                time.sleep(0.01)
        self.drain()
        self._writer.close()
        log.info(
            "recorder: %d messages written to %s (%d dropped)",
            self.stats.written,
            self.path,
            self.stats.dropped,
        )
