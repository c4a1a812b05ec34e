"""The benchmarks' zenoh modes: peers link to each other directly (what makes a hop one transit),
clients only through the router."""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest

from handover.bench.zenoh_modes import ZENOH_MODES, process_settings
from handover.tools.procs import ManagedProcess
from handover.transport.bus import open_session
from tests.helpers import wait_until

KEY = "handover/test/zenoh_modes"


def _deliveries_after_the_router_stops(
    mode: str, router_process: tuple[str, ManagedProcess]
) -> tuple[int, Callable[[], int]]:
    ep, router = router_process
    got: list[bytes] = []
    lock = threading.Lock()

    def on(sample: object) -> None:
        with lock:
            got.append(sample.payload.to_bytes())  # type: ignore[attr-defined]

    def count() -> int:
        with lock:
            return len(got)

    sub_s = open_session(process_settings(mode, ep))
    pub_s = open_session(process_settings(mode, ep))
    try:
        sub_s.declare_subscriber(KEY, on)
        pub = pub_s.declare_publisher(KEY)
        # until delivered (the subscription, and for peers the direct link, take a moment)
        wait_until(lambda: (pub.put(b"before"), count() > 0)[1], 20, "a first delivery")
        # peers: the direct link exists once the router's gossip named each to the other
        if mode == "peer":
            wait_until(lambda: any(True for _ in pub_s.info.peers_zid()), 20, "a direct peer link")
        router.stop()
        before = count()
        for _ in range(20):
            pub.put(b"after")
            threading.Event().wait(0.05)
        return before, count
    finally:
        pub_s.close()
        sub_s.close()


def test_peers_keep_delivering_to_each_other_when_the_router_is_gone(
    router_process: tuple[str, ManagedProcess],
) -> None:
    before, count = _deliveries_after_the_router_stops("peer", router_process)
    assert count() >= before + 15  # the direct link carried them (a few may race the stop)


def test_clients_deliver_only_through_the_router(
    router_process: tuple[str, ManagedProcess],
) -> None:
    before, count = _deliveries_after_the_router_stops("client", router_process)
    assert count() <= before + 2  # at most what was in flight when the router stopped


def test_each_peer_listens_on_its_own_loopback_port_and_modes_are_checked() -> None:
    a, b = (process_settings("peer", "tcp/127.0.0.1:7447") for _ in range(2))
    assert a.mode == "peer" and a.connect == ("tcp/127.0.0.1:7447",)
    assert a.listen != b.listen and all(ep.startswith("tcp/127.0.0.1:") for ep in a.listen)
    c = process_settings("client", "tcp/127.0.0.1:7447")
    assert c.mode == "client" and c.listen == ()
    with pytest.raises(ValueError, match="one of client, peer"):
        process_settings("router", "tcp/127.0.0.1:7447")
    assert ZENOH_MODES == ("client", "peer")
