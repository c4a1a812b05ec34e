"""Hostile and broken traffic for the deployment tests (run inside a lab namespace).

``attack``: open a session (possibly without a certificate, with a forged one, over plain
TCP...) and publish well-formed arm targets, body frames and a liveliness token that only
other hosts may publish. Writes a JSON summary to ``--out``: whether the session opened, and
what was sent.

``flood``: during a handover, from a sensor host, publish a mix of malformed, NaN,
out-of-range, replayed, duplicated and time-travelling frames on that host's sensor key (and
some on a key the host may not publish), at ``--rate`` for ``--duration``. Writes the number
sent per category to ``--out``.

Zenoh settings: the host's environment (HANDOVER_ZENOH_*, as the services get it), then the
usual ``-e``/``-c``/``--cfg`` flags on top.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from handover import codec
from handover.k4abt import NUM_JOINTS
from handover.keys import ARM_STATE, ARM_TARGET, SENSOR_BODY, key
from handover.msgs import ArmState, ArmTarget, Body, BodyFrame, PoseTarget
from handover.transport.bus import open_session
from handover.transport.zenoh_config import add_zenoh_args, settings_from_args

#: seq of every attack arm target starts here (the tests look for it)
ATTACK_SEQ = 9_000_000


def _frame(
    sensor_id: str, seq: int, marker: int, t_ns: int | None = None, offset_m: float = 0.0
) -> BodyFrame:
    t = time.time_ns() if t_ns is None else t_ns
    pos = np.zeros((NUM_JOINTS, 3), dtype=np.float32)
    pos[:, 2] = 1.5 + offset_m
    q = np.zeros((NUM_JOINTS, 4), dtype=np.float32)
    q[:, 0] = 1.0
    body = Body(
        body_id=1,
        position_in_camera_m=pos,
        orientation_in_camera_wxyz=q,
        confidence=np.full(NUM_JOINTS, 3, dtype=np.uint8),
    )
    return BodyFrame(
        sensor_id=sensor_id,
        seq=seq,
        sensor_time_ns=t,
        host_time_ns=t,
        bodies_in_view=marker,
        body=body,
    )


def _target(seq: int, state: ArmState | None) -> ArmTarget:
    """Where the arms are now (so the controller would accept it), or a fixed pose."""
    if state is not None:
        left, right = state.left.pose, state.right.pose
    else:
        q = np.array([0.0, 1.0, 0.0, 0.0])
        left = PoseTarget(
            position_in_robot_m=np.array([0.6, 0.3, 0.3]), orientation_in_robot_wxyz=q
        )
        right = PoseTarget(
            position_in_robot_m=np.array([0.6, -0.3, 0.3]), orientation_in_robot_wxyz=q
        )
    return ArmTarget(seq=seq, stamp_ns=time.time_ns(), mode="track", left=left, right=right)


def _arm_state(session: zenoh.Session, timeout_s: float) -> ArmState | None:
    got: list[ArmState] = []
    ev = threading.Event()

    def on(sample: zenoh.Sample) -> None:
        try:
            got.append(codec.decode(ArmState, sample.payload.to_bytes()))
            ev.set()
        except codec.DecodeError:
            pass

    sub = session.declare_subscriber(ARM_STATE, on)
    ev.wait(timeout_s)
    sub.undeclare()
    return got[-1] if got else None


def _open(args: argparse.Namespace) -> zenoh.Session:
    return open_session(settings_from_args(args), max_wait_s=args.open_timeout)


# -- attack --------------------------------------------------------------------------------------
def attack(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {"open": False, "sent": {}}
    t0 = time.monotonic()
    try:
        session = _open(args)
    except zenoh.ZError as exc:
        out["error"] = str(exc)[:300]
        out["tried_s"] = round(time.monotonic() - t0, 2)
        return out
    out["open"] = True
    sent: Counter[str] = Counter()
    try:
        pubs: list[tuple[str, zenoh.Publisher, Any]] = []
        state = _arm_state(session, 3.0) if args.targets else None
        out["arm_state_seen"] = state is not None
        if args.targets:
            pubs.append(("arm_target", session.declare_publisher(ARM_TARGET), None))
        for sid in args.frames:
            pubs.append(
                (f"frames_{sid}", session.declare_publisher(key(SENSOR_BODY, sensor_id=sid)), sid)
            )
        tokens = [session.liveliness().declare_token(f"handover/alive/{n}") for n in args.token]
        sent.update({f"token_{n}": 1 for n in args.token})
        # Let the declarations reach the router before the first put (as `handover estop` does).
        threading.Event().wait(0.5)
        for i in range(args.n):
            for name, pub, sid in pubs:
                payload = (
                    codec.encode(_target(args.seq + i, state))
                    if sid is None
                    else codec.encode(_frame(sid, args.seq + i, args.marker))
                )
                pub.put(payload)
                sent[name] += 1
            threading.Event().wait(1.0 / args.rate)
        threading.Event().wait(args.linger)
        for tok in tokens:
            tok.undeclare()
    finally:
        session.close()
    out["sent"] = dict(sent)
    return out


# -- flood ---------------------------------------------------------------------------------------
CATEGORIES = (
    "garbage",
    "truncated",
    "not_a_map",
    "version",
    "wrong_type",
    "nan",
    "out_of_range",
    "bad_quaternion",
    "replayed",
    "duplicate",
    "future",
    "past",
)


class Flood:
    def __init__(self, session: zenoh.Session, sensor_id: str, marker: int) -> None:
        self.sensor_id = sensor_id
        self.marker = marker
        self.key = key(SENSOR_BODY, sensor_id=sensor_id)
        self.rng = np.random.default_rng(int.from_bytes(os.urandom(4), "little"))
        self.lock = threading.Lock()
        self.latest: tuple[bytes, BodyFrame] | None = None
        self.history: deque[tuple[float, bytes]] = deque(maxlen=600)
        self.sub = session.declare_subscriber(self.key, self._on_real)
        self.pub = session.declare_publisher(self.key)

    def _on_real(self, sample: zenoh.Sample) -> None:
        raw = sample.payload.to_bytes()
        try:
            f = codec.decode(BodyFrame, raw)
        except codec.DecodeError:
            return
        if f.bodies_in_view >= 100:  # ours
            return
        with self.lock:
            self.latest = (raw, f)
            self.history.append((time.monotonic(), raw))

    def wait_real(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if self.latest is not None:
                    return True
            threading.Event().wait(0.02)
        return False

    def _base(self) -> tuple[bytes, BodyFrame]:
        with self.lock:
            if self.latest is not None:
                return self.latest
        f = _frame(self.sensor_id, 1, self.marker)
        return codec.encode(f), f

    def _mutate(self, **changes: Any) -> bytes:
        raw, _ = self._base()
        d = msgpack.unpackb(raw, raw=False)
        body = (
            d.get("body")
            or msgpack.unpackb(codec.encode(_frame(self.sensor_id, 1, 0)), raw=False)["body"]
        )
        for k, v in changes.items():
            if k.startswith("body."):
                body[k[5:]] = v
            else:
                d[k] = v
        d["body"] = body
        d["bodies_in_view"] = self.marker
        return msgpack.packb(d, use_bin_type=True)  # type: ignore[no-any-return]

    def payload(self, cat: str) -> bytes | None:
        n = NUM_JOINTS
        if cat == "garbage":
            return os.urandom(int(self.rng.integers(1, 512)))
        if cat == "truncated":
            raw, _ = self._base()
            return raw[: len(raw) // 2]
        if cat == "not_a_map":
            return msgpack.packb([1, 2, 3])  # type: ignore[no-any-return]
        if cat == "version":
            return self._mutate(schema_version=99)
        if cat == "wrong_type":
            return self._mutate(seq="not a number")
        if cat == "nan":
            return self._mutate(
                **{"body.position_in_camera_m": np.full((n, 3), np.nan, dtype="<f4").tobytes()}
            )
        if cat == "out_of_range":
            return self._mutate(
                **{"body.position_in_camera_m": np.full((n, 3), 1e4, dtype="<f4").tobytes()}
            )
        if cat == "bad_quaternion":
            return self._mutate(
                **{"body.orientation_in_camera_wxyz": np.full((n, 4), 3.0, dtype="<f4").tobytes()}
            )
        if cat == "replayed":
            with self.lock:
                old = [raw for t, raw in self.history if time.monotonic() - t > 1.0]
            return old[int(self.rng.integers(len(old)))] if old else None
        if cat == "duplicate":
            with self.lock:
                return self.latest[0] if self.latest is not None else None
        _, f = self._base()
        shift = 3600 * 10**9 if cat == "future" else -3600 * 10**9
        t = max(f.host_time_ns + shift, 0)
        return codec.encode(
            f.model_copy(
                update={"seq": f.seq + 1, "host_time_ns": t, "bodies_in_view": self.marker}
            )
        )


def flood(args: argparse.Namespace) -> dict[str, Any]:
    session = _open(args)
    sent: Counter[str] = Counter()
    skipped: Counter[str] = Counter()
    try:
        fl = Flood(session, args.sensor_id, args.marker)
        others = [session.declare_publisher(key(SENSOR_BODY, sensor_id=s)) for s in args.foreign]
        got_real = fl.wait_real(5.0)
        period = 1.0 / args.rate
        t_end = time.monotonic() + args.duration
        next_t = time.monotonic()
        i = 0
        next_large = time.monotonic()
        while time.monotonic() < t_end:
            cat = CATEGORIES[i % len(CATEGORIES)]
            i += 1
            p = fl.payload(cat)
            if p is None:
                skipped[cat] += 1
            else:
                fl.pub.put(p)
                sent[cat] += 1
            now = time.monotonic()
            if now >= next_large:  # one oversized payload a second (1.2 MB > the codec's 1 MiB)
                next_large = now + 1.0
                fl.pub.put(b"\x80" * (1 << 20) + os.urandom(200_000))
                sent["too_large"] += 1
                for o in others:  # frames on a sensor key this host may not publish
                    o.put(codec.encode(_frame(args.sensor_id, ATTACK_SEQ + i, args.marker)))
                    sent["foreign_key"] += 1
            next_t += period
            threading.Event().wait(max(next_t - time.monotonic(), 0.0))
    finally:
        session.close()
    return {
        "open": True,
        "real_frames_seen": got_real,
        "sent": dict(sent),
        "skipped": dict(skipped),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("attack")
    a.add_argument("--targets", action="store_true", help="publish arm targets")
    a.add_argument("--frames", nargs="*", default=[], help="publish body frames of these sensors")
    a.add_argument("--token", nargs="*", default=[], help="declare handover/alive/<name>")
    a.add_argument("-n", type=int, default=50)
    a.add_argument("--rate", type=float, default=50.0)
    a.add_argument("--linger", type=float, default=0.5)
    a.add_argument("--seq", type=int, default=ATTACK_SEQ, help="first seq of what is sent")
    f = sub.add_parser("flood")
    f.add_argument("--sensor-id", required=True)
    f.add_argument("--foreign", nargs="*", default=[], help="sensor ids this host may not publish")
    f.add_argument("--rate", type=float, default=200.0)
    f.add_argument("--duration", type=float, default=4.0)
    for sp in (a, f):
        sp.add_argument("--out", required=True)
        sp.add_argument("--marker", type=int, default=100)
        sp.add_argument("--open-timeout", type=float, default=5.0)
        add_zenoh_args(sp)
    args = p.parse_args(argv)
    result = attack(args) if args.cmd == "attack" else flood(args)
    Path(args.out).write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
