"""Latency of each message through the pipeline, stage by stage, across processes.

Router, fusion, planner and arm controller (sim backend) run as their own processes on loopback;
this process plays both sensors (frames of the scripted occlusion, stamped with the time they
are published) and listens to the fused hands and the arm targets. Every message carries the
stamps of its own path, all on the one system clock the processes share:

* frame published (``BodyFrame.host_time_ns``, set here);
* fusion received it (``FusedHands.host_time_ns``) and published the hands (``published_ns``);
* planner received those hands (``ArmTarget.source_recv_ns``) and published the target
  (``published_ns``), which names its hands by ``source_stamp_ns``;
* this process received the target.

So each target has its own sensor → fusion hop, fusion time, fusion → planner hop, planner time
and planner → listener hop, summing to its end-to-end latency, and the percentiles are of
those per-message figures (not differences of percentiles). Only the first target computed from
a given frame counts (later ones reuse the same, aging, hands).

Cases: the nominal load (30 Hz per sensor), then 2× overload of each stage in turn: the input
(60 Hz per sensor: twice the frames for the fusion and twice the hands for the planner), the
fusion alone (``added_work_s``: each frame costs twice the frame interval, so it can take half
the frames offered), the planner alone (each step costs twice the interval of the hands it is
offered). With latest-sample delivery on the control path every latency must stay bounded:
the last third of a run no worse than the first.
"""

from __future__ import annotations

import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from handover import codec
from handover.bench.zenoh_modes import (
    ZENOH_MODES,
    check_zenoh_mode,
    process_settings,
    wait_for_peer_links,
)
from handover.keys import ARM_TARGET, FUSED_HANDS, SENSOR_BODY, key
from handover.msgs import ArmTarget, BodyFrame, FusedHands
from handover.sim.scenario import load_scenario
from handover.sim.sessions import simulate_scripted_occlusion
from handover.tools.procs import ManagedProcess, free_port, handover_cmd, wait_for_port
from handover.transport.bus import open_session
from handover.transport.realtime import (
    RECOMMENDED_PRIORITIES,
    apply_realtime_priority,
    restore_ordinary_scheduling,
)
from handover.transport.zenoh_config import ZenohSettings

__all__ = ["STAGES", "Case", "default_cases", "main", "run"]

# A process that only forwards samples: the zenoh transport cost of a stage without its work.
_RELAY = """
import sys, threading
from handover.transport.bus import open_session
from handover.transport.realtime import apply_realtime_priority
from handover.transport.zenoh_config import ZenohSettings
apply_realtime_priority(int(sys.argv[4]))
s = open_session(ZenohSettings.model_validate_json(sys.argv[1]))
apply_realtime_priority(int(sys.argv[4]))
pub = s.declare_publisher(sys.argv[3], express=True)
s.declare_subscriber(sys.argv[2], lambda smp: pub.put(smp.payload.to_bytes()))
threading.Event().wait()
"""

#: Per-message figures, in path order; ``end_to_end`` is their sum.
STAGES = (
    "sensor→fusion",
    "fusion",
    "fusion→planner",
    "planner",
    "planner→listener",
    "end_to_end",
)


@dataclass(frozen=True)
class Case:
    name: str
    rate_hz: float
    fusion_work_s: float = 0.0
    planner_work_s: float = 0.0


def default_cases(rate_hz: float = 30.0, n_sensors: int = 2) -> list[Case]:
    frames_s = 2.0 / (rate_hz * n_sensors)  # twice the interval of the frames the fusion gets
    return [
        Case("1× (nominal)", rate_hz),
        Case("input 2×", 2 * rate_hz),
        Case("fusion 2×", rate_hz, fusion_work_s=frames_s),
        # the planner is offered one fused hands per frame: the same interval
        Case("planner 2×", rate_hz, planner_work_s=frames_s),
    ]


def _pct(x: list[float]) -> dict[str, float]:
    a = np.array(x) if x else np.array([np.nan])
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(np.max(a)),
        "n": float(len(x)),
    }


@dataclass
class _Seen:
    #: publish times of our frames (= their stamps); fused hands by stamp: (fusion received,
    #: fusion published), and when we received them; targets: (source stamp, planner received,
    #: planner published, we received)
    frames: set[int]
    hands: dict[int, tuple[int, int]]
    hands_recv: dict[int, int]
    targets: list[tuple[int, int, int, int]]
    relay: list[float]
    seen_sources: set[int]


def _priorities(realtime: bool) -> dict[str, int]:
    """Each process's SCHED_FIFO priority (0: ordinary). This process plays the sensors, so
    it takes theirs; a relay stands for the hops it replaces."""
    p = RECOMMENDED_PRIORITIES
    prio = {
        "router": p["router"],
        "arm_ctrl": p["arm_ctrl"],
        "fusion": p["fusion"],
        "planner": p["planner"],
        "sensors": p["kinect_top"],
        "relay": p["fusion"],
    }
    return prio if realtime else dict.fromkeys(prio, 0)


def _start_stage(
    name: str, z: ZenohSettings, logs: Path, work_s: float = 0.0, priority: int = 0
) -> ManagedProcess:
    argv = handover_cmd(
        "run", name, *z.to_args(), "--set", f"realtime_priority={priority}",
        *(("--set", f"added_work_s={work_s!r}") if work_s else ()),
    )  # fmt: skip
    return ManagedProcess(name, argv, log_path=logs / f"{name}.log")


def run(
    seconds: float = 10.0,
    cases: list[Case] | None = None,
    zenoh_mode: str = "client",
    realtime: bool = False,
) -> dict[str, Any]:
    """``realtime``: every process of the pipeline, this one included, under SCHED_FIFO at a
    real cell's priorities (:data:`RECOMMENDED_PRIORITIES`); this process's threads go back
    to ordinary scheduling when it returns."""
    check_zenoh_mode(zenoh_mode)  # before any process is started
    prio = _priorities(realtime)
    if realtime:
        apply_realtime_priority(prio["sensors"])  # fails here, before anything is started
    try:
        return _measure(seconds, cases, zenoh_mode, prio)
    finally:
        if realtime:
            restore_ordinary_scheduling()


def _measure(
    seconds: float, cases: list[Case] | None, zenoh_mode: str, prio: dict[str, int]
) -> dict[str, Any]:
    sc = load_scenario("default")
    cases = cases or default_cases(30.0, len(sc.sensor_ids))
    top_rate = max(c.rate_hz for c in cases)
    frames = [f for _, f in simulate_scripted_occlusion(sc, 0, duration_s=seconds).frames]
    by_sensor = {sid: [f for f in frames if f.sensor_id == sid] for sid in sc.sensor_ids}
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    # every process's session alike (a peer's listen port is the system's pick: port 0)
    z = process_settings(zenoh_mode, ep)
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as td:
        logs = Path(td)
        procs = [
            ManagedProcess(
                "router",
                handover_cmd("router", "-l", ep, "--realtime-priority", str(prio["router"])),
                log_path=logs / "router.log",
            )
        ]
        try:
            wait_for_port("127.0.0.1", port)
            procs.append(_start_stage("arm_ctrl", z, logs, priority=prio["arm_ctrl"]))
            # the bare transport of the same three hops, through two relay processes
            for a, b in (("bench/relay/0", "bench/relay/1"), ("bench/relay/1", "bench/relay/2")):
                procs.append(
                    ManagedProcess(
                        "relay",
                        [
                            sys.executable,
                            "-c",
                            _RELAY,
                            z.model_dump_json(),
                            a,
                            b,
                            str(prio["relay"]),
                        ],
                        log_path=logs / "relay.log",
                    )
                )
            s = open_session(z)
            apply_realtime_priority(prio["sensors"])  # zenoh's threads of this session
            lock = threading.Lock()
            seen = _Seen(set(), {}, {}, [], [], set())
            t_start = [0]

            def on_hands(sample: Any) -> None:
                now = time.time_ns()
                m = codec.decode(FusedHands, sample.payload.to_bytes())
                if m.stamp_ns >= t_start[0] > 0:
                    with lock:
                        seen.hands.setdefault(m.stamp_ns, (m.host_time_ns, m.published_ns))
                        seen.hands_recv.setdefault(m.stamp_ns, now)

            def on_target(sample: Any) -> None:
                now = time.time_ns()
                m = codec.decode(ArmTarget, sample.payload.to_bytes())
                src = m.source_stamp_ns
                if src >= t_start[0] > 0 and src not in seen.seen_sources:
                    with lock:
                        seen.seen_sources.add(src)
                        seen.targets.append((src, m.source_recv_ns, m.published_ns, now))

            def on_relay(sample: Any) -> None:
                now = time.time_ns()
                sent = int.from_bytes(sample.payload.to_bytes()[:8], "little")
                if sent >= t_start[0] > 0:
                    with lock:
                        seen.relay.append((now - sent) / 1e6)

            s.declare_subscriber("bench/relay/2", on_relay)
            relay_pub = s.declare_publisher("bench/relay/0", express=True)
            s.declare_subscriber(FUSED_HANDS, on_hands)
            s.declare_subscriber(ARM_TARGET, on_target)
            pubs = {
                sid: s.declare_publisher(key(SENSOR_BODY, sensor_id=sid), express=True)
                for sid in sc.sensor_ids
            }
            for case in cases:
                stages = [
                    _start_stage("fusion", z, logs, case.fusion_work_s, prio["fusion"]),
                    _start_stage("planner", z, logs, case.planner_work_s, prio["planner"]),
                ]
                try:
                    _warm_up(s, pubs, by_sensor, stages + procs)
                    if zenoh_mode == "peer":  # every other process but the router
                        wait_for_peer_links(s, len(procs) - 1 + len(stages))
                    out[case.name] = _run_case(
                        case, seconds, by_sensor, pubs, relay_pub, seen, lock, t_start
                    )
                    out[case.name]["expected_rate_hz"] = case.rate_hz
                finally:
                    for p in stages:
                        p.stop()
            s.close()
        finally:
            for p in reversed(procs):
                p.stop()
    out["_meta"] = {
        "seconds": seconds,
        "top_rate_hz": top_rate,
        "zenoh_mode": zenoh_mode,
        "priorities": prio,
    }
    return out


def _frame(f: BodyFrame, seq: int, now: int) -> bytes:
    return codec.encode(
        f.model_copy(update={"seq": seq, "host_time_ns": now, "sensor_time_ns": now})
    )


_seq = [0]


def _warm_up(
    s: Any, pubs: dict[str, Any], by_sensor: dict[str, list[BodyFrame]], procs: list[ManagedProcess]
) -> None:
    """Feed frames until the new fusion and planner answer with targets from them."""
    got = threading.Event()
    sub = s.declare_subscriber(
        ARM_TARGET,
        lambda smp: (
            got.set()
            if codec.decode(ArmTarget, smp.payload.to_bytes()).source_stamp_ns > 0
            else None
        ),
    )
    deadline = time.monotonic() + 90
    k = 0
    while not got.wait(1 / 30):
        for sid, fs in by_sensor.items():
            _seq[0] += 1
            pubs[sid].put(_frame(fs[k % len(fs)], _seq[0], time.time_ns()))
        k += 1
        if time.monotonic() > deadline:
            raise RuntimeError("services did not start: " + "; ".join(p.tail(3) for p in procs))
    sub.undeclare()
    time.sleep(0.5)  # let the new planner settle into tracking


def _run_case(
    case: Case,
    seconds: float,
    by_sensor: dict[str, list[BodyFrame]],
    pubs: dict[str, Any],
    relay_pub: Any,
    seen: _Seen,
    lock: threading.Lock,
    t_start: list[int],
) -> dict[str, Any]:
    with lock:
        seen.frames.clear()
        seen.hands.clear()
        seen.hands_recv.clear()
        seen.targets.clear()
        seen.relay.clear()
        seen.seen_sources.clear()
    period = 1.0 / case.rate_hz
    n = int(seconds * case.rate_hz)
    t_start[0] = time.time_ns()
    t0 = time.monotonic()
    nsens = len(by_sensor)
    for k in range(n):
        for i, (sid, fs) in enumerate(by_sensor.items()):
            due = t0 + k * period + period * i / nsens  # sensors interleaved evenly
            while (d := due - time.monotonic()) > 0:
                time.sleep(d)
            _seq[0] += 1
            now = time.time_ns()
            payload = _frame(fs[k % len(fs)], _seq[0], now)
            with lock:
                seen.frames.add(now)
            pubs[sid].put(payload)
            if i == 0:  # the bare-transport baseline rides along at one sensor's rate
                relay_pub.put(time.time_ns().to_bytes(8, "little") + payload[8:])
    time.sleep(max(0.5, 20 * (case.fusion_work_s + case.planner_work_s)))
    with lock:
        frames = set(seen.frames)
        hands = dict(seen.hands)
        hands_recv = dict(seen.hands_recv)
        targets = sorted(seen.targets)
        relay = list(seen.relay)
    per: dict[str, list[float]] = {k: [] for k in STAGES}
    unmatched = 0
    for src, p_recv, p_pub, ours in targets:
        h = hands.get(src)
        sent = src  # a frame's stamp is its publish time (the sim calibration has no offset)
        if h is None or src not in frames or not (p_recv and p_pub and h[1]):
            unmatched += 1
            continue
        f_recv, f_pub = h
        parts = (f_recv - sent, f_pub - f_recv, p_recv - f_pub, p_pub - p_recv, ours - p_pub)
        for name, v in zip(STAGES, (*parts, ours - sent), strict=True):
            per[name].append(v / 1e6)
    e2e = per["end_to_end"]
    third = len(e2e) // 3
    fused = [(t - st) / 1e6 for st, t in hands_recv.items() if st in frames]
    return {
        "stages": {k: _pct(v) for k, v in per.items()},
        "end_to_end_first_third": _pct(e2e[:third]),
        "end_to_end_last_third": _pct(e2e[-third:] if third else []),
        "sensor→fused_at_listener": _pct(fused),
        "zenoh_3_hops_relays": _pct(relay),
        "frames_sent": len(frames),
        "hands_seen": len(hands),
        "targets_from_new_frames": len(targets),
        "unmatched_targets": unmatched,
        "fusion_work_ms": 1e3 * case.fusion_work_s,
        "planner_work_ms": 1e3 * case.planner_work_s,
    }


def main(
    seconds: float = 10.0, zenoh_mode: str = "client", realtime: bool = False
) -> dict[str, Any]:
    r = run(seconds, zenoh_mode=zenoh_mode, realtime=realtime)
    how = "zenoh clients of the router" if zenoh_mode == "client" else "zenoh peers linked directly"
    sched = "ordinary scheduling"
    if realtime:
        pr = r["_meta"]["priorities"]
        sched = "SCHED_FIFO " + ", ".join(f"{k} {v}" for k, v in pr.items())
    print(
        "pipeline latency per message (router, fusion, planner, arm_ctrl in their own processes "
        f"on loopback, {how}; {sched}; {seconds:g} s per case); ms"
    )
    head = f"  {'stage':22}" + "".join(f"{c:>9}" for c in ("p50", "p99", "max"))
    for name, v in r.items():
        if name.startswith("_"):
            continue
        work = []
        if v["fusion_work_ms"]:
            work.append(f"fusion +{v['fusion_work_ms']:.1f} ms/frame")
        if v["planner_work_ms"]:
            work.append(f"planner +{v['planner_work_ms']:.1f} ms/step")
        print(
            f"\n{name}: {v['expected_rate_hz']:g} Hz per sensor"
            + (f", {', '.join(work)}" if work else "")
            + f"; {v['frames_sent']} frames → {v['hands_seen']} fused hands → "
            f"{v['targets_from_new_frames']} targets from new frames"
        )
        print(head)
        rows = [*v["stages"].items()]
        rows += [
            ("e2e first third", v["end_to_end_first_third"]),
            ("e2e last third", v["end_to_end_last_third"]),
            ("bare 3 hops (relays)", v["zenoh_3_hops_relays"]),
        ]
        for stage, p in rows:
            print(
                f"  {stage:22}{p['p50_ms']:9.2f}{p['p99_ms']:9.2f}{p['max_ms']:9.2f}"
                f"   n={p['n']:.0f}"
            )
    print(
        "\n  target: end-to-end p99 ≤ 5 ms at 30 Hz per sensor; under each 2× overload, "
        "bounded (last third no worse than the first)"
    )
    return r


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seconds", nargs="?", type=float, default=10.0)
    ap.add_argument("--zenoh-mode", choices=ZENOH_MODES, default="client")
    ap.add_argument("--realtime", action="store_true")
    a = ap.parse_args()
    main(a.seconds, a.zenoh_mode, a.realtime)
