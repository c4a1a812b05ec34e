"""How the processes of a benchmark join zenoh on one host: as clients of the router, or as
peers that also link to each other directly."""

from __future__ import annotations

import threading
import time
from typing import Any

from handover.transport.zenoh_config import ZenohSettings

__all__ = ["ZENOH_MODES", "check_zenoh_mode", "process_settings", "wait_for_peer_links"]

#: ``client``: every sample goes publisher → router → subscriber (two transits), the default
#: deployment. ``peer``: each process also listens on its own loopback port, which the router's
#: gossip hands to the other peers; they link directly, so a hop is one transit.
ZENOH_MODES = ("client", "peer")


def check_zenoh_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`ZENOH_MODES`; ``ValueError`` naming them otherwise."""
    if mode not in ZENOH_MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(ZENOH_MODES)}, got {mode!r}")
    return mode


def process_settings(mode: str, router_endpoint: str) -> ZenohSettings:
    """The session of one benchmark process. A peer listens on a loopback port the system
    picks when it binds (port 0: no race for a port chosen beforehand); gossip passes on the
    port it got."""
    if check_zenoh_mode(mode) == "client":
        return ZenohSettings(connect=(router_endpoint,))
    return ZenohSettings(mode="peer", connect=(router_endpoint,), listen=("tcp/127.0.0.1:0",))


def wait_for_peer_links(session: Any, n: int, timeout_s: float = 20.0) -> None:
    """Until ``session`` (a peer) links directly to ``n`` other peers: the router's gossip
    names them to each other a moment after they join, and samples sent before that go through
    the router, which would be measured as peer hops. Only this session's own links are seen
    here; the other processes' links to each other form by the same gossip at the same time."""
    deadline = time.monotonic() + timeout_s
    tick = threading.Event()
    while (k := sum(1 for _ in session.info.peers_zid())) < n:
        if time.monotonic() > deadline:
            raise RuntimeError(f"{k} of {n} direct peer links within {timeout_s:g} s")
        tick.wait(0.02)
