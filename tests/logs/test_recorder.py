"""Record → replay → export, including a recorder killed with SIGKILL."""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from handover import codec
from handover.keys import SENSOR_BODY, key
from handover.logs.export import export_json
from handover.logs.mcap_io import ReadReport, iter_log
from handover.logs.recorder import Recorder
from handover.logs.replay import replay
from handover.logs.well_known import MESSAGE_ENCODING_JSON, SCHEMA_ENCODING_JSONSCHEMA
from handover.msgs import BodyFrame
from handover.tools.procs import ManagedProcess
from handover.transport.bus import RawSample
from tests.helpers import make_frame, wait_until

TOP = key(SENSOR_BODY, sensor_id="top")


def _publish_paced(pub, n: int, period_s: float, jitter: np.ndarray | None = None) -> list[bytes]:  # type: ignore[no-untyped-def]
    sent = []
    t0 = time.monotonic()
    due = t0
    for i in range(n):
        due += period_s + (0.0 if jitter is None else float(jitter[i]))
        while (d := due - time.monotonic()) > 0:
            time.sleep(d)
        payload = codec.encode(make_frame(i, seed=i))
        pub.put_raw(payload)
        sent.append(payload)
    return sent


def _wait_linked(send: Callable[[], None], count: Callable[[], int], what: str) -> int:
    """Send probes until one arrives, one in flight at a time; the count once linked.

    A probe sent before the subscription reached the router is lost, one sent after arrives
    within milliseconds, so once one has arrived no other is still on its way: later counts
    minus the returned one are exact.
    """

    def probe() -> bool:
        send()
        deadline = time.monotonic() + 1.0
        while count() == 0 and time.monotonic() < deadline:
            threading.Event().wait(0.005)
        return count() > 0

    wait_until(probe, what=what)
    return count()


def test_record_replay_round_trip_is_byte_identical_with_timing(
    bus_factory, tmp_path: Path
) -> None:  # type: ignore[no-untyped-def]
    producer, rec_bus = bus_factory("producer"), bus_factory("recorder")
    out = tmp_path / "log.mcap"
    rec = Recorder(rec_bus, out, "handover/**", flush_interval_s=0.2)
    stop = threading.Event()
    th = threading.Thread(target=rec.run, args=(stop,))
    th.start()
    pub = producer.publisher(TOP, BodyFrame, block=True)

    base = _wait_linked(
        lambda: pub.put(make_frame(10_000)), lambda: rec.stats.received, "recorder linked"
    )
    rng = np.random.default_rng(1)
    sent = _publish_paced(pub, 60, 0.02, rng.uniform(0, 0.02, 60))
    wait_until(lambda: rec.stats.received >= base + len(sent), what="recorder got everything")
    stop.set()
    th.join(10)
    report = ReadReport()
    records = [
        r for r in iter_log(out, report=report) if codec.decode(BodyFrame, r.data).seq < 10_000
    ]
    assert report.complete and not report.truncated
    assert [r.data for r in records] == sent
    assert all(r.schema_name == "handover.BodyFrame" for r in records)
    assert all(r.publish_ns > 0 for r in records)

    # Replay into a subscriber and compare bytes and inter-arrival times.
    got: list[RawSample] = []
    listener = bus_factory("listener")
    listener.subscribe(TOP, None, mode="fifo", depth=1000, wake=False, on_sample=got.append)
    replayer = bus_factory("replayer")
    link_pub = replayer.publisher(TOP, BodyFrame, block=True)
    base = _wait_linked(lambda: link_pub.put(make_frame(10_001)), lambda: len(got), "listener")
    stats = replay(replayer.session, out, rate=1.0, keys=[TOP])
    wait_until(lambda: len(got) >= base + stats.published, what="replayed samples")
    replayed = [s for s in got if codec.decode(BodyFrame, s.payload).seq < 10_000]
    assert [s.payload for s in replayed] == sent
    orig_dt = np.diff([r.log_ns for r in records]) / 1e6
    rep_dt = np.diff([s.recv_ns for s in replayed]) / 1e6
    err = np.abs(rep_dt - orig_dt)
    # Both sides are receive times on a shared 2-core machine, so single intervals carry
    # scheduler jitter: the typical interval must match closely, the tail loosely.
    p50, p90 = (float(v) for v in np.percentile(err, [50, 90]))
    assert p50 < 3.0 and p90 < 10.0, f"interval error p50 {p50:.2f} ms, p90 {p90:.2f} ms"
    total_orig = (records[-1].log_ns - records[0].log_ns) / 1e9
    total_rep = (replayed[-1].recv_ns - replayed[0].recv_ns) / 1e9
    assert abs(total_rep - total_orig) < 0.05


def test_replay_rate_scales_time(bus_factory, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from handover.logs.mcap_io import LogWriter

    out = tmp_path / "paced.mcap"
    with LogWriter(out) as w:
        for i in range(11):
            w.write(TOP, codec.encode(make_frame(i)), 1_000_000_000 + i * 50_000_000, 0)
    s = bus_factory("r")
    t0 = time.monotonic()
    st = replay(s.session, out, rate=2.0)
    assert st.published == 11
    assert 0.2 <= time.monotonic() - t0 < 0.5  # 0.5 s of log at 2× → 0.25 s
    with pytest.raises(ValueError, match="rate"):
        replay(s.session, out, rate=0.0)


def test_sigkilled_recorder_loses_at_most_one_second_and_replays(
    router_endpoint: str, bus_factory, tmp_path: Path
) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "killed.mcap"
    rec = ManagedProcess(
        "record",
        [sys.executable, "-m", "handover", "record", "-e", router_endpoint, "-o", str(out)],
        log_path=tmp_path / "rec.log",
    )
    producer = bus_factory("producer")
    pub = producer.publisher(TOP, BodyFrame, block=True)
    # wait until the recorder is writing
    wait_until(lambda: out.exists() and out.stat().st_size > 0, what="log file created")
    sent_at: dict[int, float] = {}
    t_end = time.monotonic() + 3.0
    i = 0
    while time.monotonic() < t_end:
        pub.put(make_frame(i))
        sent_at[i] = time.monotonic()
        i += 1
        time.sleep(0.01)
    kill_t = time.monotonic()
    rec.kill9()
    report = ReadReport()
    seqs = [codec.decode(BodyFrame, r.data).seq for r in iter_log(out, report=report)]
    assert not report.complete  # no footer: the writer never finished
    assert seqs, "nothing recovered"
    last = max(seqs)
    lost_s = kill_t - sent_at[last]
    assert lost_s <= 1.0, f"lost the last {lost_s:.2f} s"
    # everything before the tear is there, in order (the first few may predate the subscription)
    tail = [s for s in seqs if s >= seqs[0]]
    assert tail == list(range(seqs[0], last + 1))
    got: list[RawSample] = []
    listener = bus_factory("listener")
    listener.subscribe(TOP, None, mode="fifo", depth=10_000, wake=False, on_sample=got.append)
    replayer = bus_factory("replayer")
    link_pub = replayer.publisher(TOP, BodyFrame, block=True)
    base = _wait_linked(lambda: link_pub.put(make_frame(10_001)), lambda: len(got), "listener")
    st = replay(replayer.session, out, rate=None)
    assert st.published == len(seqs)
    wait_until(lambda: len(got) >= base + len(seqs), what="replay of the torn log")


def test_export_json_reads_back_with_valid_schemas(tmp_path: Path) -> None:
    from handover.logs.mcap_io import LogWriter
    from handover.msgs import FusedHands, HandEstimate

    src, dst = tmp_path / "a.mcap", tmp_path / "a.json.mcap"
    h = HandEstimate(
        position_in_robot_m=[0.7, 0.2, 0.5],
        weights=[1.0, 0.2],
        occluded=np.array([False, True]),
        stale=np.array([False, False]),
    )
    fused = FusedHands(
        seq=1,
        stamp_ns=1,
        host_time_ns=2,
        method="weighted",
        sensor_ids=("top", "bottom"),
        left=h,
        right=h,
    )
    with LogWriter(src) as w:
        w.write(TOP, codec.encode(make_frame(1)), 10, 9)
        w.write("handover/fusion/hands", codec.encode(fused), 11, 10)
        w.write("handover/unknown/thing", b"\x01\x02", 12, 11)
    stats = export_json(src, dst)
    assert stats.written == 2 and stats.skipped == {"KeyError": 1}

    from mcap.reader import make_reader

    with open(dst, "rb") as f:
        reader = make_reader(f)
        n = 0
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == MESSAGE_ENCODING_JSON
            assert schema is not None and schema.encoding == SCHEMA_ENCODING_JSONSCHEMA
            js = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(js)
            jsonschema.validate(json.loads(message.data), js)
            n += 1
        assert n == 2
    with pytest.raises(ValueError, match="different output"):
        export_json(src, src)
