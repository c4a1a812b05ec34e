"""Every key's rate during a ``handover up``, measured on the recorded log, against the table.

What is asserted is what happened (messages counted at the recorder, over each key's own
active span, in log time); the margins hold on a loaded 2-core machine, and the test itself
has no wall-clock bound.
"""

from __future__ import annotations

import itertools
import re
from collections import defaultdict
from pathlib import Path

import msgpack
import pytest

from handover import codec
from handover.cli.common import register_services
from handover.config import load_settings
from handover.keys import BASE_CMD, KEYS, SIM_OUTCOME, KeyInfo
from handover.logs.mcap_io import iter_log, key_matches
from handover.msgs import BaseCommand, Health
from handover.tools.launcher import UpOptions, run_up

#: Measured / nominal must lie within these, per key (default below). Event-driven keys get
#: their own: fused hands are one per frame that arrives (two 30 Hz sensors, minus the frames
#: without a body or dropped, plus the heartbeat), arm targets one per planner tick plus one
#: per fused update (100-160 Hz).
MARGINS: dict[str, tuple[float, float]] = {
    "handover/fusion/hands": (0.6, 1.2),
    "handover/arm/target": (100 / 160 * 0.85, 1.15),
}
DEFAULT_MARGIN = (0.85, 1.15)

#: The service whose loop publishes the key. A loop that cannot keep its rate (it reports
#: ``loop_ticks`` and ``loop_overruns`` in its health) publishes at most once a step: the
#: lower bound is then taken from the rate the loop achieved, and the test prints what the
#: machine allowed. A loop that is saturated (its mean rate below SATURATED of the rate its
#: settings ask for: the machine, not the schedule, set its pace) steps unevenly: its steps
#: come in bursts between stalls, so even a loop faster than the key on average is slower
#: than it for much of the run, and a sub-rate loses every period of those spells and of its
#: stalls past ``Periodic``'s catch-up. Its floor is SATURATED_MARGIN of the slower of the key
#: and the loop. Measured on arm/state (100 Hz) in busy runs: 80 Hz with arm_ctrl at 137 Hz of
#: its 1000, 78 Hz at 229 Hz, 69.6 Hz at 116 Hz (69 % of its steps overran; gaps between
#: states median 12.7 ms, p95 29.6 ms). On such a loop the rate cannot tell a schedule that
#: keeps its phase from one that loses it; that is what the ``Periodic`` tests in
#: tests/transport/test_runtime.py check (a jittery loop keeps the average), and what this
#: test checks whenever the loop keeps up.
LOOP_OF = {
    "handover/arm/state": "arm_ctrl",
    "handover/sim/world": "world",
    "handover/sim/truth": "world",
    "handover/base/state": "world",
    "handover/base/cmd": "planner",
    "handover/planner/status": "planner",
    "handover/arm/target": "planner",
    "handover/sensors/{sensor_id}/body": "kinect_{sensor_id}",
    "handover/fusion/hands": "fusion",
}
#: Keys published on a schedule of their own (not a loop's sub-rate), by service.
PUBLISHER_OF = LOOP_OF | {"handover/fusion/calibration": "fusion"}
#: A gap in a service's own 1 Hz health longer than this is the process stalled (the machine
#: did not run it): its keys' rate is also taken over the time it ran. Measured in a busy
#: suite run (stop 18): the fusion's health and its 1 Hz calibration both skipped the same
#: three ticks (gaps of 2.0 s), 0.8 Hz of 1 over the run, 1.06 Hz over the time it ran.
STALL_GAP_S = 1.5

#: Below a loop's achieved rate a sub-rate loses ticks to its jitter: this much is allowed.
LOOP_MARGIN = 0.7
#: A loop whose mean rate is below this share of its settings' ``rate_hz`` is saturated.
SATURATED = 0.9
#: A saturated loop's sub-rates are allowed down to this share of min(key rate, loop rate).
SATURATED_MARGIN = 0.5


def _concrete(pattern: str) -> str:
    return re.sub(r"\{[a-z_]+\}", "*", pattern)


@pytest.fixture(scope="module")
def up_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("rates")
    rec = tmp / "up.mcap"
    r = run_up(UpOptions(experiment=1, seed=1, record=rec, log_dir=tmp / "logs", timeout_s=120))
    assert not r.died, f"services died: {r.died}"
    assert r.outcome is not None, "no outcome"
    return rec


def _loop_rates(path: Path) -> dict[str, tuple[float, float]]:
    """Each service's mean loop rate during the run and the share of its steps that overran:
    steps taken (``loop_ticks``) and overruns between its first and last health, over the
    time between them."""
    ticks: dict[str, list[tuple[int, int, int]]] = defaultdict(list)
    for rec in iter_log(path, ["handover/health/*"]):
        h = codec.decode(Health, rec.data)
        if "loop_ticks" in h.counters:
            ticks[h.service].append((h.stamp_ns, h.counters["loop_ticks"], h.loop_overruns))
    return {
        k: (
            (v[-1][1] - v[0][1]) / ((v[-1][0] - v[0][0]) / 1e9),
            (v[-1][2] - v[0][2]) / max(v[-1][1] - v[0][1], 1),
        )
        for k, v in ticks.items()
        if len(v) >= 2 and v[-1][0] > v[0][0]
    }


def _stalled_s(path: Path) -> dict[str, float]:
    """Per service: the time its own health says it was not running (the part of each gap
    between consecutive healths beyond one period, for gaps over STALL_GAP_S)."""
    stamps: dict[str, list[int]] = defaultdict(list)
    for rec in iter_log(path, ["handover/health/*"]):
        stamps[codec.decode(Health, rec.data).service].append(rec.log_ns)
    out = {}
    for service, ts in stamps.items():
        gaps = [(b - a) / 1e9 for a, b in itertools.pairwise(sorted(ts))]
        out[service] = sum(g - 1.0 for g in gaps if g > STALL_GAP_S)
    return out


def _asked_hz(service: str) -> float:
    """The loop rate the service's default settings ask for (what ``handover up`` runs); 0
    for a service without one (the fusion steps on arriving frames)."""
    register_services()
    settings, _ = load_settings(service)
    return float(getattr(settings, "rate_hz", 0.0))


def _times(path: Path) -> dict[str, list[int]]:
    out: dict[str, list[int]] = defaultdict(list)
    for rec in iter_log(path):
        out[rec.key].append(rec.log_ns)
    return out


#: Keys whose ``seq`` numbers their own messages one by one (others count their publisher's
#: ticks, shared between keys): for these the span of ``seq`` says how many were sent.
OWN_SEQ = (BASE_CMD,)


def _published(path: Path) -> dict[str, int]:
    """Per :data:`OWN_SEQ` key, how many its publisher sent from the first recorded message
    to the last (the span of their ``seq``): on a loaded machine the transport drops
    best-effort samples on the way to the recorder, and what the publisher did is the rate;
    what arrived is reported beside it. A sparse key like the base's 10 Hz commands (~20 in
    a run) loses a fifth of its rate to five drops (a busy suite run, stop 27)."""
    seqs: dict[str, list[int]] = defaultdict(list)
    for rec in iter_log(path, list(OWN_SEQ)):
        try:
            obj = msgpack.unpackb(rec.data, raw=False)
        except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError):
            continue
        if isinstance(obj, dict) and isinstance(obj.get("seq"), int):
            seqs[rec.key].append(obj["seq"])
    return {k: v[-1] - v[0] + 1 for k, v in seqs.items() if len(v) >= 2 and v == sorted(v)}


@pytest.mark.slow
def test_every_key_publishes_at_the_rate_of_the_table(up_log: Path) -> None:
    times = _times(up_log)
    published = _published(up_log)
    lost: dict[str, int] = {}
    loops = _loop_rates(up_log)
    stalled = _stalled_s(up_log)
    measured: dict[str, float] = {}
    failures = []
    table: list[KeyInfo] = [k for k in KEYS if k.rate_hz is not None]
    for info in table:
        assert info.rate_hz is not None
        keys = [k for k in times if key_matches(_concrete(info.pattern), k)]
        assert keys, f"nothing on {info.pattern} during the handover"
        for k in keys:
            ts = sorted(times[k])
            if info.pattern == SIM_OUTCOME:
                # at the end, repeated at 1 Hz while the launcher stops everything: never two
                # at once (the verdict was once put twice within 50 µs)
                assert all(b - a > 0.5e9 for a, b in itertools.pairwise(ts)), ts
                if len(ts) < 3:
                    continue
            assert len(ts) >= 3, (k, len(ts))
            span_s = (ts[-1] - ts[0]) / 1e9
            hz = (len(ts) - 1) / span_s
            measured[k] = hz
            sid = k.split("/")[2] if info.pattern.startswith("handover/sensors/") else ""
            publisher = PUBLISHER_OF.get(info.pattern, "").format(sensor_id=sid)
            stall_s = min(stalled.get(publisher, 0.0), 0.5 * span_s)
            hz_running = (len(ts) - 1) / (span_s - stall_s)  # over the time it ran
            sent = published.get(k, len(ts))
            if sent > len(ts):
                lost[k] = sent - len(ts)
            hz_sent = (max(sent, len(ts)) - 1) / span_s  # what the publisher did
            lo, hi = MARGINS.get(info.pattern, DEFAULT_MARGIN)
            floor = lo * info.rate_hz
            loop = loops.get(LOOP_OF.get(info.pattern, "").format(sensor_id=sid))
            if loop is not None:
                loop_hz, _ = loop
                service = LOOP_OF[info.pattern].format(sensor_id=sid)
                if loop_hz < info.rate_hz:
                    floor = min(floor, LOOP_MARGIN * loop_hz)
                if loop_hz < SATURATED * _asked_hz(service):
                    floor = min(floor, SATURATED_MARGIN * min(info.rate_hz, loop_hz))
            if not (floor <= max(hz, hz_running, hz_sent) and hz <= hi * info.rate_hz):
                failures.append(
                    f"{k}: {hz:.1f} Hz against {info.rate_hz:g} ({info.rate}), allowed "
                    f"{floor:.1f}-{hi * info.rate_hz:.1f}"
                    + (f" ({hz_running:.2f} Hz over the time {publisher} ran)" if stall_s else "")
                )
    report = "\n".join(f"{k}: {v:.1f} Hz" for k, v in sorted(measured.items()))
    report += "\nlost on the way to the recorder: " + (
        ", ".join(f"{k} {n} of {published[k]}" for k, n in sorted(lost.items())) or "none"
    )
    report += "\nstalled: " + ", ".join(f"{k} {v:.1f} s" for k, v in sorted(stalled.items()))
    report += "\nloops: " + ", ".join(
        f"{k} {hz:.1f} Hz ({over:.0%} overran)" for k, (hz, over) in sorted(loops.items())
    )
    print(report)
    assert not failures, "\n".join(failures) + "\nmeasured:\n" + report


@pytest.mark.slow
def test_base_commands_each_have_their_own_sequence_number(up_log: Path) -> None:
    cmds = [codec.decode(BaseCommand, r.data) for r in iter_log(up_log, [BASE_CMD])]
    assert len(cmds) >= 3
    seqs = [c.seq for c in cmds]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), seqs
    assert {c.goal_id for c in cmds if c.mode == "goto"} == {1}
