"""Whether a session's transports closed: zenoh drops what was queued on a closed one.

zenoh closes a transport whose blocking queue stays full for longer than
``transport/link/tx/queue/congestion_control/block/wait_before_close`` (5 s by default): a
subscriber that stalls that long loses its link at the router, and with it every message the
router had queued for it, while the publisher's ``put`` returned normally. A client then
reconnects by itself. Nothing in the data says so; the session's transport events do.
"""

from __future__ import annotations

import threading
from types import TracebackType

import zenoh

__all__ = ["BLOCK_WAIT_BEFORE_CLOSE", "TransportWatch"]

#: The zenoh config key (µs) for how long a blocked queue may stay full before its transport
#: is closed.
BLOCK_WAIT_BEFORE_CLOSE = "transport/link/tx/queue/congestion_control/block/wait_before_close"


class TransportWatch:
    """Counts the transports of ``session`` that open and close from now on (thread-safe);
    ``history=True`` also counts those already open as opened."""

    def __init__(self, session: zenoh.Session, *, history: bool = False) -> None:
        self._lock = threading.Lock()
        self._opened = 0
        self._closed = 0
        self._listener = session.info.declare_transport_events_listener(
            self._on_event, history=history
        )

    def _on_event(self, event: zenoh.TransportEvent) -> None:
        with self._lock:
            if event.kind == zenoh.SampleKind.DELETE:
                self._closed += 1
            else:
                self._opened += 1

    @property
    def closed(self) -> int:
        """Transports that closed since the watch began."""
        with self._lock:
            return self._closed

    @property
    def opened(self) -> int:
        """Transports that opened since the watch began (a client's reconnections among them)."""
        with self._lock:
            return self._opened

    def close(self) -> None:
        self._listener.undeclare()

    def __enter__(self) -> TransportWatch:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
