"""The benchmarks' zenoh modes: peers link to each other directly (what makes a hop one transit),
clients only through the router."""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest

from handover.bench.zenoh_modes import ZENOH_MODES, process_settings, wait_for_peer_links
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
            wait_for_peer_links(pub_s, 1)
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


def test_a_peer_listens_on_a_loopback_port_of_its_own_and_modes_are_checked() -> None:
    a = process_settings("peer", "tcp/127.0.0.1:7447")
    # its own port, picked by the system when it binds
    assert a.mode == "peer" and a.connect == ("tcp/127.0.0.1:7447",)
    assert a.listen == ("tcp/127.0.0.1:0",)
    c = process_settings("client", "tcp/127.0.0.1:7447")
    assert c.mode == "client" and c.listen == ()
    with pytest.raises(ValueError, match="one of client, peer"):
        process_settings("router", "tcp/127.0.0.1:7447")
    assert ZENOH_MODES == ("client", "peer")


@pytest.mark.parametrize("mode", ZENOH_MODES)
def test_the_hop_bench_measures_every_sample_in_either_mode(mode: str) -> None:
    from handover.bench import hop_bench

    r = hop_bench.run(rate_hz=100.0, n=60, zenoh_mode=mode)
    assert r["n"] == 60 and r["lost"] == 0
    assert 0.0 < r["p50_ms"] <= r["p99_ms"] <= r["max_ms"] < 1000.0


def test_wait_for_peer_links_says_how_many_it_saw() -> None:
    class Info:
        def peers_zid(self) -> list[str]:
            return ["one"]

    class Session:
        info = Info()

    wait_for_peer_links(Session(), 1, timeout_s=1.0)
    with pytest.raises(RuntimeError, match="1 of 2 direct peer links"):
        wait_for_peer_links(Session(), 2, timeout_s=0.1)


def test_bench_passes_the_zenoh_mode_on(monkeypatch: pytest.MonkeyPatch) -> None:
    from handover.bench import hop_bench, pipeline_bench
    from handover.cli import main

    seen: list[tuple[str, ...]] = []
    monkeypatch.setattr(hop_bench, "main", lambda rate, n, mode: seen.append(("hop", mode)))
    monkeypatch.setattr(
        pipeline_bench,
        "main",
        lambda s, mode, realtime: seen.append(("pipeline", mode, "fifo" if realtime else "")),
    )
    assert main(["bench", "hop", "--zenoh-mode", "peer"]) == 0
    assert main(["bench", "pipeline", "--zenoh-mode", "peer", "--seconds", "1"]) == 0
    assert main(["bench", "pipeline", "--realtime"]) == 0
    assert main(["bench", "hop"]) == 0
    assert seen == [
        ("hop", "peer"),
        ("pipeline", "peer", ""),
        ("pipeline", "client", "fifo"),
        ("hop", "client"),
    ]
    assert main(["bench", "hop", "--realtime"]) == 2  # only the pipeline takes it


def test_the_pipeline_bench_runs_each_process_at_a_real_cells_priority() -> None:
    from handover.bench.pipeline_bench import _priorities
    from handover.transport.realtime import RECOMMENDED_PRIORITIES as R

    assert set(_priorities(False).values()) == {0}
    p = _priorities(True)
    assert (p["arm_ctrl"], p["router"], p["fusion"], p["planner"]) == (
        R["arm_ctrl"],
        R["router"],
        R["fusion"],
        R["planner"],
    )
    assert p["sensors"] == R["kinect_top"] == R["kinect_bottom"]
