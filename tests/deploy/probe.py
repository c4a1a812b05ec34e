"""An observer process for the multi-host tests: what it sees on the bus, as JSON lines.

Runs inside one of the lab's namespaces (``ip netns exec``) with that host's zenoh settings
(from the environment, as the services get them) and appends one JSON object per event to
``--out``, each with ``t`` = this host's wall clock (ns) at reception. All namespaces share
one kernel clock, so the test compares these times with its own ``time.time_ns()``.

Event kinds (``k``): ``hands`` (fused hands), ``state`` (arm state), ``target`` (arm target),
``frame`` (a sensor frame), ``event`` (planner transition), ``outcome`` (the judge),
``health``, ``alive`` (liveliness), ``raw`` (payloads on ``--raw`` keys that fail to decode),
``open`` (the session is up).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import IO, Any

import zenoh

from handover import codec
from handover.keys import (
    ALIVE_ALL,
    ARM_STATE,
    ARM_TARGET,
    FUSED_HANDS,
    HEALTH_ALL,
    PLANNER_EVENTS,
    SENSOR_BODY_ALL,
    SIM_OUTCOME,
    parse_alive_key,
)
from handover.msgs import (
    ArmState,
    ArmTarget,
    BodyFrame,
    FusedHands,
    Health,
    PlannerEvent,
    SimOutcome,
)
from handover.transport.bus import open_session
from handover.transport.zenoh_config import settings_from_args


class Sink:
    def __init__(self, out: IO[str]) -> None:
        self._out = out
        self._lock = threading.Lock()

    def emit(self, kind: str, t: int, **data: Any) -> None:
        line = json.dumps({"k": kind, "t": t, **data}, separators=(",", ":"))
        with self._lock:
            self._out.write(line + "\n")
            self._out.flush()


def _xyz(p: Any) -> list[float]:
    return [round(float(v), 5) for v in p]


def _describe(key: str, payload: bytes) -> tuple[str, dict[str, Any]] | None:
    if key == FUSED_HANDS:
        h = codec.decode(FusedHands, payload)
        return "hands", {
            "host": h.host_time_ns,
            "ids": list(h.sensor_ids),
            "stale": [bool(s) for s in h.left.stale],
            "w": [round(float(w), 3) for w in h.left.weights],
            "valid": [h.left.valid, h.right.valid],
        }
    if key == ARM_STATE:
        s = codec.decode(ArmState, payload)
        return "state", {
            "status": s.status,
            "pl": _xyz(s.left.pose.position_in_robot_m),
            "pr": _xyz(s.right.pose.position_in_robot_m),
            "tl": _xyz(s.left.target.position_in_robot_m),
            "tr": _xyz(s.right.target.position_in_robot_m),
            "seq": s.seq,
        }
    if key == ARM_TARGET:
        a = codec.decode(ArmTarget, payload)
        return "target", {
            "seq": a.seq,
            "mode": a.mode,
            "l": _xyz(a.left.position_in_robot_m),
            "r": _xyz(a.right.position_in_robot_m),
        }
    if key.startswith("handover/sensors/"):
        f = codec.decode(BodyFrame, payload)
        return "frame", {"key": key, "sensor": f.sensor_id, "seq": f.seq, "host": f.host_time_ns}
    if key == PLANNER_EVENTS:
        e = codec.decode(PlannerEvent, payload)
        return "event", {"from": e.from_state, "to": e.to_state, "reason": e.reason}
    if key == SIM_OUTCOME:
        o = codec.decode(SimOutcome, payload)
        return "outcome", {
            "success": o.success,
            "reason": o.reason,
            "duration": o.duration_s,
            "detail": o.detail,
        }
    if key.startswith("handover/health/"):
        h2 = codec.decode(Health, payload)
        return "health", {
            "service": h2.service,
            "pid": h2.pid,
            "status": h2.status,
            "counters": dict(h2.counters),
            "gauges": dict(h2.gauges),
            "detail": h2.detail,
        }
    return None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", required=True)
    p.add_argument("--frames", action="store_true", help="also log every sensor frame")
    p.add_argument("--raw", nargs="*", default=[], help="log undecodable payloads on these keys")
    args = p.parse_args(argv)
    settings = settings_from_args(argparse.Namespace())
    stop = threading.Event()
    with open(args.out, "a", encoding="utf-8") as out:
        sink = Sink(out)
        session = open_session(settings, stop)
        keys = [FUSED_HANDS, ARM_STATE, ARM_TARGET, PLANNER_EVENTS, SIM_OUTCOME, HEALTH_ALL]
        if args.frames:
            keys.append(SENSOR_BODY_ALL)
        subs = []

        def on_sample(sample: zenoh.Sample) -> None:
            t = time.time_ns()
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            try:
                got = _describe(key, payload)
            except codec.DecodeError as exc:
                sink.emit("raw", t, key=key, bytes=len(payload), error=exc.kind)
                return
            if got is not None:
                sink.emit(got[0], t, **got[1])

        for k in keys:
            subs.append(session.declare_subscriber(k, on_sample))

        def on_alive(sample: zenoh.Sample) -> None:
            # a simulated part's token is handover/alive/<name>/simulated: the name, not the tag
            token = parse_alive_key(str(sample.key_expr))
            if token is None:
                return
            sink.emit(
                "alive",
                time.time_ns(),
                name=token.name,
                simulated=token.simulated,
                up=sample.kind == zenoh.SampleKind.PUT,
            )

        subs.append(session.liveliness().declare_subscriber(ALIVE_ALL, on_alive, history=True))
        sink.emit("open", time.time_ns())
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
        finally:
            for s in subs:
                s.undeclare()
            session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
