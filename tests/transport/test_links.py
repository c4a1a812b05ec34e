"""zenoh closes a link whose blocking queue stays full past ``wait_before_close``, and the
session's transport events are what say so (the data does not)."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from handover.tools.procs import ManagedProcess, free_port, wait_for_port
from handover.transport.bus import open_session
from handover.transport.links import BLOCK_WAIT_BEFORE_CLOSE, TransportWatch
from handover.transport.zenoh_config import SHM_OPTIMIZATION, ZenohSettings
from tests.helpers import wait_until

#: The router's patience with a full queue, shortened from zenoh's 5 s to keep the test short.
ROUTER_WAIT_S = 1.0
#: The longest the subscriber stops reading, and the publisher publishes. It stops until the
#: publisher is done, which is once the router has given up on the stalled link: a fixed stall
#: raced the fill of the buffers on a busy machine (CI: no close within 20 s of a 3 s stall).
MAX_STALL_S = 30.0
#: At most this many 8 kB messages (800 MB) are published waiting for the close.
MAX_MESSAGES = 100_000


@pytest.fixture
def impatient_router(tmp_path: Path) -> Iterator[str]:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = ManagedProcess(
        "router",
        [
            sys.executable,
            "-m",
            "handover",
            "router",
            "-l",
            ep,
            "--cfg",
            f"{BLOCK_WAIT_BEFORE_CLOSE}:{round(ROUTER_WAIT_S * 1e6)}",
        ],
        log_path=tmp_path / "router.log",
    )
    wait_for_port("127.0.0.1", port)
    yield ep
    p.stop()


def test_a_subscriber_stalled_past_the_routers_patience_loses_its_link_and_the_watch_says_so(
    impatient_router: str,
) -> None:
    # no shared memory: the bytes must queue on the links, as they do between hosts
    settings = ZenohSettings(connect=(impatient_router,), extra={SHM_OPTIMIZATION: "false"})
    sub_s, pub_s = open_session(settings), open_session(settings)
    watch = TransportWatch(sub_s)
    got: list[int] = []
    stalled, published = threading.Event(), threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        if not stalled.is_set():
            stalled.set()
            published.wait(MAX_STALL_S)  # stops reading; the router's queue to it fills
        got.append(int.from_bytes(sample.payload.to_bytes()[:8], "little"))

    sub = sub_s.declare_subscriber("t/stall", on_sample)
    pub = pub_s.declare_publisher(
        "t/stall",
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )
    try:
        wait_until(lambda: bool(pub.matching_status.matching), 10, "the subscriber")
        # Publish until a put blocks, not a fixed amount: the sockets on the way hold what the
        # kernel lets them grow to (a receive buffer may reach 32 MB here, net.ipv4.tcp_rmem),
        # and a fixed 32 MB once fitted, so no put blocked and no link closed (CI, stop 23). A
        # put that blocks half the router's patience means its queue to the stalled subscriber
        # is full and it is waiting: it closes that link, and the put returns. (The watch
        # itself cannot end the loop: the stalled session reads the close only once it reads.)
        n, blocked = 0, False
        deadline = time.monotonic() + MAX_STALL_S
        try:
            while not blocked and n < MAX_MESSAGES and time.monotonic() < deadline:
                t0 = time.monotonic()
                pub.put(n.to_bytes(8, "little") + bytes(8184))
                blocked = time.monotonic() - t0 >= ROUTER_WAIT_S / 2
                n += 1
        finally:
            published.set()
        assert blocked, f"{n} puts, none held back by the router"
        assert stalled.is_set()
        wait_until(
            lambda: watch.closed >= 1, 20, f"the router to close the stalled link ({n} sent)"
        )
        wait_until(lambda: watch.opened >= 1, 20, "the client to reconnect")
        # what the router had queued for it went with the link; what it did get is in order
        assert len(got) < n
        assert got == sorted(got)
    finally:
        sub.undeclare()
        watch.close()
        pub.undeclare()
        sub_s.close()
        pub_s.close()


def test_the_watch_counts_nothing_while_the_link_holds(router_endpoint: str) -> None:
    s = open_session(ZenohSettings(connect=(router_endpoint,)))
    try:
        with TransportWatch(s) as quiet, TransportWatch(s, history=True) as seen:
            s.put("t/quiet", b"x")
            wait_until(lambda: seen.opened == 1, 10, "the open link to be reported")
            assert (quiet.opened, quiet.closed, seen.closed) == (0, 0, 0)
    finally:
        s.close()
