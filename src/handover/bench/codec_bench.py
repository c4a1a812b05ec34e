"""Codec cost of a 32-joint body frame against the same frame as JSON lists of dicts."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from handover import codec
from handover.k4abt import JOINT_NAMES, NUM_JOINTS
from handover.msgs import Body, BodyFrame

__all__ = ["make_body_frame", "run"]


def make_body_frame(seed: int = 0) -> BodyFrame:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(NUM_JOINTS, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return BodyFrame(
        sensor_id="top",
        seq=123456,
        sensor_time_ns=1_700_000_000_000_000_000,
        host_time_ns=1_700_000_000_001_000_000,
        bodies_in_view=1,
        body=Body(
            body_id=1,
            position_in_camera_m=rng.uniform(-1.5, 1.5, (NUM_JOINTS, 3)),
            orientation_in_camera_wxyz=q,
            confidence=rng.integers(0, 4, NUM_JOINTS),
        ),
    )


class _JsonJoint(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    position: Annotated[
        list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=3, max_length=3)
    ]
    orientation: Annotated[
        list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=4, max_length=4)
    ]
    confidence: Annotated[int, Field(ge=0, le=3)]


class _JsonFrame(BaseModel):
    """The naive representation: a list of per-joint dicts, validated by pydantic."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    schema_version: int
    sensor_id: str
    seq: int
    sensor_time_ns: int
    host_time_ns: int
    bodies_in_view: int
    body_id: int
    joints: Annotated[list[_JsonJoint], Field(min_length=NUM_JOINTS, max_length=NUM_JOINTS)]


def _as_json_dict(f: BodyFrame) -> dict[str, Any]:
    assert f.body is not None
    b = f.body
    return {
        "schema_version": 1,
        "sensor_id": f.sensor_id,
        "seq": f.seq,
        "sensor_time_ns": f.sensor_time_ns,
        "host_time_ns": f.host_time_ns,
        "bodies_in_view": f.bodies_in_view,
        "body_id": b.body_id,
        "joints": [
            {
                "name": JOINT_NAMES[i],
                "position": b.position_in_camera_m[i].tolist(),
                "orientation": b.orientation_in_camera_wxyz[i].tolist(),
                "confidence": int(b.confidence[i]),
            }
            for i in range(NUM_JOINTS)
        ],
    }


def _per_call_us(fn: Callable[[], object], seconds: float) -> float:
    n = 0
    t0 = time.perf_counter()
    deadline = t0 + seconds
    while True:
        for _ in range(200):
            fn()
        n += 200
        t = time.perf_counter()
        if t >= deadline:
            return (t - t0) / n * 1e6


def run(seconds: float = 1.0, repeats: int = 5) -> dict[str, float]:
    frame = make_body_frame()
    wire = codec.encode(frame)
    as_dict = _as_json_dict(frame)
    js = json.dumps(as_dict).encode()

    def ours() -> object:
        return codec.decode(BodyFrame, codec.encode(frame))

    def baseline() -> object:
        return _JsonFrame.model_validate(json.loads(json.dumps(_as_json_dict(frame))))

    def baseline_wire_only() -> object:
        # The JSON path without building its dicts from arrays: the most favourable to JSON.
        return _JsonFrame.model_validate(json.loads(json.dumps(as_dict)))

    # Interleave repeats so machine noise hits both sides alike; keep the best of each.
    ours_us, base_us, base_wire_us, enc_us, dec_us = [], [], [], [], []
    for _ in range(repeats):
        ours_us.append(_per_call_us(ours, seconds / repeats))
        base_us.append(_per_call_us(baseline, seconds / repeats))
        base_wire_us.append(_per_call_us(baseline_wire_only, seconds / repeats))
        enc_us.append(_per_call_us(lambda: codec.encode(frame), seconds / repeats / 2))
        dec_us.append(_per_call_us(lambda: codec.decode(BodyFrame, wire), seconds / repeats / 2))
    a = np.ones(96, dtype=np.float32)
    ref_us = _per_call_us(a.max, 0.2)
    out = {
        "codec_roundtrip_us": min(ours_us),
        "encode_us": min(enc_us),
        "decode_validate_us": min(dec_us),
        "json_roundtrip_us": min(base_us),
        "json_roundtrip_wire_only_us": min(base_wire_us),
        "speedup_vs_json": min(base_us) / min(ours_us),
        "speedup_vs_json_wire_only": min(base_wire_us) / min(ours_us),
        "msgpack_bytes": float(len(wire)),
        "json_bytes": float(len(js)),
        "size_ratio": len(js) / len(wire),
        "numpy_small_reduction_us": ref_us,
    }
    return out


def main(seconds: float = 2.0) -> dict[str, float]:
    r = run(seconds)
    print("codec: 32-joint BodyFrame, encode + decode + validate")
    print(
        f"  msgpack codec      {r['codec_roundtrip_us']:7.1f} µs  (encode {r['encode_us']:.1f}, "
        f"decode+validate {r['decode_validate_us']:.1f})   target ≤ 20 µs"
    )
    print(
        f"  JSON list of dicts {r['json_roundtrip_us']:7.1f} µs  "
        f"({r['json_roundtrip_wire_only_us']:.1f} without building the dicts)"
    )
    print(
        f"  speed-up           {r['speedup_vs_json']:7.1f}×  "
        f"({r['speedup_vs_json_wire_only']:.1f}× against JSON's best case)   target ≥ 10×"
    )
    print(
        f"  size               {r['msgpack_bytes']:.0f} B vs {r['json_bytes']:.0f} B = "
        f"{r['size_ratio']:.1f}× smaller   target ≥ 3×"
    )
    print(
        "  machine reference: one numpy reduction on 96 floats = "
        f"{r['numpy_small_reduction_us']:.2f} µs"
    )
    return r
