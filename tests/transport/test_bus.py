"""The bus over a real zenoh router on loopback: typed pub/sub, bounded inboxes, bad payloads."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from handover import codec
from handover.keys import SENSOR_BODY, key
from handover.msgs import BodyFrame, Calibration, SensorCalibration
from handover.transport.bus import Bus
from tests.helpers import make_frame, sync_link, wait_until

TOP = key(SENSOR_BODY, sensor_id="top")
BOTTOM = key(SENSOR_BODY, sensor_id="bottom")


def test_typed_publish_subscribe(bus_factory) -> None:  # type: ignore[no-untyped-def]
    a, b = bus_factory("a"), bus_factory("b")
    inbox = b.subscribe("handover/sensors/*/body", BodyFrame, mode="fifo", depth=100)
    pub = a.publisher(TOP, BodyFrame, block=True)
    sync_link(pub, inbox)
    n0 = inbox.received
    for i in range(1, 6):
        pub.put(make_frame(i))
    wait_until(lambda: inbox.received >= n0 + 5, what="five samples")
    got = inbox.take()
    assert [r.msg.seq for r in got] == [1, 2, 3, 4, 5]
    assert all(r.key == TOP and r.source_ns > 0 for r in got)  # HLC timestamps kept
    with pytest.raises(TypeError, match="sends BodyFrame"):
        pub.put(
            Calibration(
                calibration_id="x",
                created_ns=0,
                reference_sensor="top",  # type: ignore[arg-type]
                sensors=(
                    SensorCalibration(
                        sensor_id="top",
                        position_in_robot_m=[0, 0, 0],
                        orientation_in_robot_wxyz=[1, 0, 0, 0],
                    ),
                ),
            )
        )


def test_latest_keeps_newest_per_key_and_bounds_memory(bus_factory) -> None:  # type: ignore[no-untyped-def]
    a, b = bus_factory("a"), bus_factory("b")
    inbox = b.subscribe("handover/sensors/*/body", BodyFrame, mode="latest", depth=1)
    # blocking publishers: this test is about the inbox, not about congestion drops
    top, bottom = (
        a.publisher(TOP, BodyFrame, block=True),
        a.publisher(BOTTOM, BodyFrame, block=True),
    )
    # both links up first (a latest inbox keeps one per key, so sync each key separately)
    sync_link(top, inbox, "top")
    sync_link(bottom, inbox, "bottom")
    n0 = inbox.received
    for i in range(1, 201):
        top.put(make_frame(i, "top"))
    bottom.put(make_frame(7, "bottom"))
    wait_until(lambda: inbox.received >= n0 + 201, what="all samples")
    got = {r.key: r.msg.seq for r in inbox.take()}
    # one sample per key survives: the newest of each; the flood on one key does not push the
    # other sensor out
    assert got == {TOP: 200, BOTTOM: 7}
    assert b.counters["overwritten"] >= 150


def test_malformed_payloads_are_counted_and_dropped(bus_factory) -> None:  # type: ignore[no-untyped-def]
    a, b = bus_factory("a"), bus_factory("b")
    inbox = b.subscribe(TOP, BodyFrame, mode="fifo", depth=20_000)
    pub = a.publisher(TOP, BodyFrame, block=True)
    sync_link(pub, inbox)
    n0 = inbox.received
    m0 = b.counters["malformed"]
    for i in range(300):
        pub.put_raw(b"\xff\x00garbage" + bytes([i % 256]))
    pub.put(make_frame(42))
    wait_until(lambda: inbox.received >= n0 + 301, what="samples")
    good = inbox.take()
    assert [r.msg.seq for r in good] == [42]
    assert b.counters["malformed"] - m0 == 300
    assert b.counters["malformed_malformed"] == 300


def test_queryable_answers(bus_factory) -> None:  # type: ignore[no-untyped-def]
    a, b = bus_factory("a"), bus_factory("b")
    cal = Calibration(
        calibration_id="c1",
        created_ns=1,
        reference_sensor="top",
        sensors=(
            SensorCalibration(
                sensor_id="top",
                position_in_robot_m=[0.1, 0, 1.0],
                orientation_in_robot_wxyz=[1, 0, 0, 0],
            ),
        ),
    )
    a.queryable("handover/fusion/calibration", lambda: cal)
    got: list[Calibration] = []
    wait_until(
        lambda: bool(got.extend(b.get("handover/fusion/calibration", Calibration, 1.0)) or got),
        what="reply",
    )
    assert got[0].calibration_id == "c1"


def test_liveliness(bus_factory) -> None:  # type: ignore[no-untyped-def]
    a, b = bus_factory("svc-a"), bus_factory("observer")
    a.declare_alive()
    seen: dict[str, bool] = {}
    b.watch_alive(seen.__setitem__)
    wait_until(lambda: seen.get("svc-a") is True, what="token seen")
    assert "svc-a" in b.alive_services(1.0)
    a.close()
    wait_until(lambda: seen.get("svc-a") is False, what="token gone")


CHILD = textwrap.dedent("""
    import sys, time
    from handover.transport.bus import Bus
    from handover.transport.zenoh_config import ZenohSettings
    from handover.msgs import BodyFrame
    from tests.helpers import make_frame
    bus = Bus(ZenohSettings(connect=(sys.argv[1],)), "child")
    inbox = bus.subscribe("handover/test/reply", BodyFrame, mode="fifo", depth=100)
    pub = bus.publisher("handover/sensors/child/body", BodyFrame)
    deadline = time.monotonic() + 20
    i = 0
    while time.monotonic() < deadline:
        pub.put(make_frame(i, "child"))
        i += 1
        got = inbox.take()
        if got:
            print("child got", got[-1].msg.seq, flush=True)
            break
        time.sleep(0.02)
    bus.close()
""")


def test_two_processes_exchange_typed_messages(bus_factory, router_endpoint: str) -> None:  # type: ignore[no-untyped-def]
    me = bus_factory("parent")
    inbox = me.subscribe("handover/sensors/child/body", BodyFrame, mode="fifo", depth=1000)
    reply = me.publisher("handover/test/reply", BodyFrame)
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, router_endpoint],
        stdout=subprocess.PIPE,
        text=True,
        cwd=str(_repo_root()),
    )
    try:
        wait_until(lambda: inbox.received > 3, timeout_s=20, what="frames from the child")
        frames = inbox.take()
        assert all(r.msg.sensor_id == "child" for r in frames)
        seqs = [r.msg.seq for r in frames]
        assert seqs == sorted(seqs)
        wait_until(
            lambda: (reply.put(make_frame(99, "parent")), proc.poll() is not None)[1],
            timeout_s=20,
            what="child exit",
        )
        out = proc.stdout.read() if proc.stdout else ""
        assert "child got 99" in out
    finally:
        proc.kill()
        proc.wait()


def _repo_root():  # type: ignore[no-untyped-def]
    from pathlib import Path

    return Path(__file__).resolve().parents[2]


def test_decode_error_kinds_are_json_serialisable_counters() -> None:
    c = {"malformed": 1, f"malformed_{codec.SchemaMismatch.kind}": 1}
    assert json.loads(json.dumps(c)) == c


def test_bus_close_is_idempotent(zsettings) -> None:  # type: ignore[no-untyped-def]
    b = Bus(zsettings, "x")
    b.close()
    b.close()
