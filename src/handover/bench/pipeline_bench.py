"""End-to-end latency: sensor frame published → fused hands → arm target, across processes.

Router, fusion, planner and arm controller (sim backend) run as their own processes on loopback;
this process plays both sensors (frames of the scripted occlusion, restamped to now) and
listens to the fused hands and the arm targets. Every arm target carries the source time of the
freshest perception it used (``source_stamp_ns``), so its latency is measured exactly, on the one
system clock all processes share. The second run doubles the sensor rate (2× overload of the
input stage): with latest-sample delivery on the control path the latency must stay bounded,
the same at the end of the run as at its start.
"""

from __future__ import annotations

import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from handover import codec
from handover.keys import ARM_TARGET, FUSED_HANDS, SENSOR_BODY, key
from handover.msgs import ArmTarget, FusedHands
from handover.sim.scenario import load_scenario
from handover.sim.sessions import simulate_scripted_occlusion
from handover.tools.procs import ManagedProcess, free_port, handover_cmd, wait_for_port
from handover.transport.bus import open_session
from handover.transport.zenoh_config import ZenohSettings

__all__ = ["main", "run"]

# A process that only forwards samples: the zenoh transport cost of a stage without its work.
_RELAY = """
import sys, threading
from handover.transport.bus import open_session
from handover.transport.zenoh_config import ZenohSettings
s = open_session(ZenohSettings(connect=(sys.argv[1],)))
pub = s.declare_publisher(sys.argv[3], express=True)
s.declare_subscriber(sys.argv[2], lambda smp: pub.put(smp.payload.to_bytes()))
threading.Event().wait()
"""


def _percentiles(x: list[float]) -> dict[str, float]:
    a = np.array(x) if x else np.array([np.nan])
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(np.max(a)),
        "n": float(len(x)),
    }


def run(
    seconds: float = 10.0, rates_hz: tuple[float, ...] = (30.0, 60.0)
) -> dict[str, dict[str, float]]:
    sc = load_scenario("default")
    frames = [f for _, f in simulate_scripted_occlusion(sc, 0, duration_s=seconds).frames]
    by_sensor = {sid: [f for f in frames if f.sensor_id == sid] for sid in sc.sensor_ids}
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as td:
        logs = Path(td)
        procs = [
            ManagedProcess("router", handover_cmd("router", "-l", ep), log_path=logs / "router.log")
        ]
        try:
            wait_for_port("127.0.0.1", port)
            for name in ("fusion", "planner", "arm_ctrl"):
                procs.append(
                    ManagedProcess(
                        name, handover_cmd("run", name, "-e", ep), log_path=logs / f"{name}.log"
                    )
                )
            # baseline in the same run: the same three hops through two relay processes
            for a, b in (("bench/relay/0", "bench/relay/1"), ("bench/relay/1", "bench/relay/2")):
                procs.append(
                    ManagedProcess(
                        "relay",
                        [sys.executable, "-c", _RELAY, ep, a, b],
                        log_path=logs / "relay.log",
                    )
                )
            s = open_session(ZenohSettings(connect=(ep,)))
            fused_lat: list[float] = []
            target_lat: list[float] = []
            t_start = [0]
            lock = threading.Lock()

            def on_hands(sample: object) -> None:
                now = time.time_ns()
                m = codec.decode(FusedHands, sample.payload.to_bytes())  # type: ignore[attr-defined]
                if m.stamp_ns >= t_start[0] > 0:
                    with lock:
                        fused_lat.append((now - m.stamp_ns) / 1e6)

            seen: set[int] = set()

            def on_target(sample: object) -> None:
                now = time.time_ns()
                m = codec.decode(ArmTarget, sample.payload.to_bytes())  # type: ignore[attr-defined]
                # the first target computed from a new perception sample: later targets reuse
                # the same (aging) sample until the next one arrives
                if m.source_stamp_ns >= t_start[0] > 0 and m.source_stamp_ns not in seen:
                    seen.add(m.source_stamp_ns)
                    with lock:
                        target_lat.append((now - m.source_stamp_ns) / 1e6)

            relay_lat: list[float] = []

            def on_relay(sample: object) -> None:
                now = time.time_ns()
                sent = int.from_bytes(sample.payload.to_bytes()[:8], "little")  # type: ignore[attr-defined]
                if sent >= t_start[0] > 0:
                    with lock:
                        relay_lat.append((now - sent) / 1e6)

            s.declare_subscriber("bench/relay/2", on_relay)
            relay_pub = s.declare_publisher("bench/relay/0", express=True)
            s.declare_subscriber(FUSED_HANDS, on_hands)
            s.declare_subscriber(ARM_TARGET, on_target)
            pubs = {
                sid: s.declare_publisher(key(SENSOR_BODY, sensor_id=sid), express=True)
                for sid in sc.sensor_ids
            }
            # wait until the services are up: the first targets arrive
            alive = threading.Event()
            s.declare_subscriber(ARM_TARGET, lambda _s: alive.set())
            if not alive.wait(60):
                raise RuntimeError("services did not start: " + "; ".join(p.tail(3) for p in procs))
            seq = 0
            for rate in rates_hz:
                fused_lat.clear()
                target_lat.clear()
                relay_lat.clear()
                period = 1.0 / rate
                t0 = time.monotonic()
                t_start[0] = time.time_ns()
                n = int(seconds * rate)
                offset = [period * 0.5 * i for i in range(len(by_sensor))]
                marks = []
                for k in range(n):
                    for i, (sid, fs) in enumerate(by_sensor.items()):
                        due = t0 + k * period + offset[i] / len(by_sensor)
                        while (d := due - time.monotonic()) > 0:
                            time.sleep(d)
                        seq += 1
                        f = fs[k % len(fs)]
                        now = time.time_ns()
                        payload = codec.encode(
                            f.model_copy(
                                update={"seq": seq, "host_time_ns": now, "sensor_time_ns": now}
                            )
                        )
                        pubs[sid].put(payload)
                        if i == 0:  # the baseline rides along at one sensor's rate
                            relay_pub.put(time.time_ns().to_bytes(8, "little") + payload[8:])
                    if k == n // 3 or k == 2 * n // 3:
                        with lock:
                            marks.append(len(target_lat))
                time.sleep(0.3)
                with lock:
                    tl = list(target_lat)
                    fl = list(fused_lat)
                first, last = tl[: marks[0]], tl[marks[1] :]
                with lock:
                    rl = list(relay_lat)
                results[f"{rate:g}Hz zenoh 3 hops (relays)"] = _percentiles(rl)
                results[f"{rate:g}Hz sensor→fused"] = _percentiles(fl)
                results[f"{rate:g}Hz sensor→target"] = _percentiles(tl)
                results[f"{rate:g}Hz sensor→target first third"] = _percentiles(first)
                results[f"{rate:g}Hz sensor→target last third"] = _percentiles(last)
            s.close()
        finally:
            for p in reversed(procs):
                p.stop()
    return results


def main(seconds: float = 10.0) -> dict[str, dict[str, float]]:
    r = run(seconds)
    print("pipeline latency (separate processes on loopback: router, fusion, planner, arm_ctrl)")
    for k, v in r.items():
        print(
            f"  {k:34} p50 {v['p50_ms']:6.2f} ms   p99 {v['p99_ms']:6.2f} ms   "
            f"max {v['max_ms']:7.2f} ms"
            f"   n={v['n']:.0f}"
        )
    for rate in ("30Hz", "60Hz"):
        if f"{rate} sensor→target" in r:
            added = (
                r[f"{rate} sensor→target"]["p99_ms"] - r[f"{rate} zenoh 3 hops (relays)"]["p99_ms"]
            )
            print(
                f"  {rate}: added by fusion + planner over the bare 3-hop transport: "
                f"p99 {added:.2f} ms"
            )
    print(
        "  target: added p99 ≤ 5 ms at 30 Hz per sensor; "
        "at 2× the last third no worse than the first"
    )
    return r


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)
