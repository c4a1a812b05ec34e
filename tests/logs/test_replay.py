"""``handover replay --fast`` delivers every message, with a router and without one, while the
machine is loaded and the subscriber is the slow end (the case that lost the tail before); and
says so, exiting 1, when its link to the router closed on the way."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from handover.keys import SENSOR_BODY, key
from handover.logs.mcap_io import LogWriter
from handover.tools.procs import ManagedProcess, free_port, handover_cmd, wait_for_port
from handover.transport.bus import open_session
from handover.transport.links import BLOCK_WAIT_BEFORE_CLOSE, TransportWatch
from handover.transport.zenoh_config import SHM_OPTIMIZATION, ZenohSettings

TOP = key(SENSOR_BODY, sensor_id="top")
#: (messages, payload bytes): 20,000 body-frame-sized messages, and 4,000 of 8 kB (above the
#: 3 kB from which zenoh would put them in the publisher's shared memory); 22 and 32 MB, more
#: than the socket buffers on the way hold, so at the end part of it is still queued.
SIZES = [(20_000, 1128), (4_000, 8192)]
#: What the subscriber spends on each message: it, not the network, is the bottleneck, so
#: the router's queue to it fills and blocking congestion control has to hold the replay.
SLOW_S = 0.0002
#: The longest a test's subscriber stops reading, and the patience of its router and its
#: replay with a full queue: longer than the test takes to cut the router (0.4-1.2 s from the
#: stall, with both cores loaded).
MAX_STALL_S = 20.0

_BURN = "while True: pass"


@pytest.fixture(scope="module", params=SIZES, ids=lambda p: f"{p[0]}x{p[1]}B")
def log_file(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    n, size = request.param
    out = tmp_path_factory.mktemp("replay") / f"{n}x{size}.mcap"
    with LogWriter(out) as w:
        for i in range(n):
            # the replay sends bytes as they are: a sequence number and padding will do
            w.write(TOP, i.to_bytes(8, "little") + bytes(size - 8), 10**9 + i * 10**6, 0)
    return out


def _count(log: Path) -> int:
    return int(log.stem.split("x")[0])


@pytest.fixture
def busy_machine(tmp_path: Path) -> Iterator[None]:
    """Two processes spinning on the CPU for the length of the test."""
    burners = [
        ManagedProcess(f"burn{i}", [sys.executable, "-c", _BURN], log_path=tmp_path / f"b{i}")
        for i in range(2)
    ]
    try:
        yield
    finally:
        for b in burners:
            b.stop(0.5)


class _Counter:
    def __init__(self, watch: TransportWatch | None = None) -> None:
        self.seqs: list[int] = []
        self.lock = threading.Lock()
        self.watch = watch

    def __call__(self, sample) -> None:  # type: ignore[no-untyped-def]
        seq = int.from_bytes(sample.payload.to_bytes()[:8], "little")
        time.sleep(SLOW_S)
        with self.lock:
            self.seqs.append(seq)

    def count(self) -> int:
        with self.lock:
            return len(self.seqs)

    def wait_for(self, n: int, idle_s: float = 15.0) -> None:
        """Until ``n`` have arrived; fails once nothing has arrived for ``idle_s``."""
        last, since = -1, time.monotonic()
        while (c := self.count()) < n:
            if c != last:
                last, since = c, time.monotonic()
            elif time.monotonic() - since > idle_s:
                links = (
                    f"; this subscriber's link closed {self.watch.closed} times"
                    if self.watch is not None
                    else ""
                )
                raise AssertionError(f"received {c} of {n}: nothing more for {idle_s:g} s{links}")
            threading.Event().wait(0.05)


def _start_fast_replay(log: Path, endpoint: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        handover_cmd("replay", str(log), "--fast", "-e", endpoint, *extra),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _result(p: subprocess.Popen[str]) -> tuple[dict[str, object], str]:
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1]), err


@pytest.mark.slow
def test_fast_replay_through_a_router_delivers_every_message_under_load(
    router_process: tuple[str, ManagedProcess], log_file: Path, busy_machine: None
) -> None:
    # The router in its own process, as deployed: not the test session's in-process one,
    # whose zenoh runtime this process's other sessions share.
    router_endpoint, _ = router_process
    s = open_session(ZenohSettings(connect=(router_endpoint,)))
    watch = TransportWatch(s)
    got = _Counter(watch)
    sub = s.declare_subscriber(TOP, got)
    try:
        p = _start_fast_replay(log_file, router_endpoint)
        res, _ = _result(p)
        n = _count(log_file)
        assert res["router"] == "external" and res["confirmed"] is True
        assert res["published"] == n and res["links_lost"] == 0
        got.wait_for(n)
    finally:
        sub.undeclare()
        watch.close()
        s.close()
    assert got.seqs == list(range(n))  # received == published, in order
    assert watch.closed == 0


@pytest.mark.slow
def test_fast_replay_with_no_router_serves_as_the_router_and_delivers_everything(
    log_file: Path, busy_machine: None
) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = _start_fast_replay(log_file, ep, "--wait-subscriber", "60")
    s = open_session(ZenohSettings(connect=(ep,)))  # retries until the replay listens
    got = _Counter()
    sub = s.declare_subscriber(TOP, got)
    n = _count(log_file)
    try:
        got.wait_for(n)
    finally:
        sub.undeclare()  # the replay lingers until its subscriber has left
        s.close()
    res, err = _result(p)
    assert "serving as the router myself" in err and ep in err
    assert res["router"] == "self" and res["subscriber_seen"] is True
    assert res["published"] == n and res["links_lost"] == 0
    assert got.seqs == list(range(n))


def test_a_replay_whose_router_restarts_mid_way_says_it_lost_messages(tmp_path: Path) -> None:
    """The barrier comes back through the new router, so only the transport events can tell
    that what was queued on the old link is gone: the replay must say so and exit 1."""
    # 48 MB, more than the sockets and queues on the way hold: with the subscriber stalled,
    # the replay cannot be done before the router goes (CI once had a replay of 22 MB that
    # finished, its barrier confirmed, before a router that it had outrun was stopped).
    n, size = 6000, 8192
    log = tmp_path / "r.mcap"
    with LogWriter(log) as w:
        for i in range(n):
            w.write(TOP, i.to_bytes(8, "little") + bytes(size - 8), 10**9 + i * 10**6, 0)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"

    def start_router(name: str) -> ManagedProcess:
        # patient: it must not give up on the stalled subscriber by itself (zenoh's 5 s)
        patience = f"{BLOCK_WAIT_BEFORE_CLOSE}:{round(MAX_STALL_S * 1e6)}"
        r = ManagedProcess(
            name, handover_cmd("router", "-l", ep, "--cfg", patience), log_path=tmp_path / name
        )
        wait_for_port("127.0.0.1", port)
        return r

    router = start_router("router1")
    s = open_session(ZenohSettings(connect=(ep,), extra={SHM_OPTIMIZATION: "false"}))
    got: list[int] = []
    stalled, released = threading.Event(), threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        if not stalled.is_set():
            stalled.set()
            released.wait(MAX_STALL_S)  # stops reading: the router's queue to it fills
        got.append(int.from_bytes(sample.payload.to_bytes()[:8], "little"))

    sub = s.declare_subscriber(TOP, on_sample)
    p = None
    try:
        p = _start_fast_replay(log, ep, "--stall-s", str(MAX_STALL_S))
        assert stalled.wait(60), "no message of the replay arrived"
        assert p.poll() is None, "the replay ended before the router was stopped"
        router.stop()
        released.set()
        router = start_router("router2")
        out, err = p.communicate(timeout=300)
    finally:
        released.set()
        if p is not None and p.poll() is None:
            p.kill()
        sub.undeclare()
        s.close()
        router.stop()
    res = json.loads(out.strip().splitlines()[-1])
    assert p.returncode == 1, err
    assert res["published"] == n and res["links_lost"] >= 1
    assert res["confirmed"] is True  # the barrier alone would have said all was well
    assert "link to the router" in err
    assert len(got) < n
