"""Codec cost of a 32-joint body frame against the same frame as JSON lists of dicts."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from handover import codec, fast_decode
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


def _interleaved_ns(fns: list[Callable[[], object]], seconds: float) -> list[list[int]]:
    clock = time.perf_counter_ns
    out: list[list[int]] = [[] for _ in fns]
    for fn in fns:  # warm up
        fn()
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for fn, acc in zip(fns, out, strict=True):
            t0 = clock()
            fn()
            acc.append(clock() - t0)
    return out


def _parts(frame: BodyFrame) -> dict[str, Callable[[], object]]:
    """Each part of encode + decode + validation on its own, to show where the time goes."""
    import msgpack

    from handover.fast_decode import _F32Group, _SmallInts, build_plan
    from handover.msgs.base import construct_unchecked as _construct

    wire = codec.encode(frame)
    obj = codec.decode_any(wire)
    b = obj["body"]
    specs = Body.array_specs
    pos, ori, conf = (b[n] for n in ("position_in_camera_m", "orientation_in_camera_wxyz",
                                     "confidence"))  # fmt: skip
    group = _F32Group([(n, specs[n]) for n in ("position_in_camera_m",
                                                "orientation_in_camera_wxyz")])  # fmt: skip
    f4 = np.dtype("<f4")
    q = np.ndarray((32, 4), f4, ori)
    sq = np.square(q, dtype=np.float64)
    rs = np.add.reduce(sq, axis=-1)
    allowed = bytes(b for b in range(256) if b & 0x7F <= 0x40)
    small = _SmallInts(specs["confidence"])
    wire_dict = codec._to_wire(frame)
    packer = codec._packer()
    plan_frame = build_plan(BodyFrame)
    assert plan_frame is not None
    scalar_fields = {k: v for k, v in obj.items() if k != "body"}
    body_vals = dict(b)
    frame_vals = dict(obj)
    return {
        "encode: message → wire dict": lambda: codec._to_wire(frame),
        "encode: msgpack pack": lambda: packer.pack(wire_dict),
        "decode: msgpack unpack": lambda: msgpack.unpackb(
            wire, raw=False, strict_map_key=True, timestamp=0, use_list=False
        ),
        "check: scalars, keys (both levels)": lambda: plan_frame({**scalar_fields, "body": None}),
        "check: float32 arrays (bound, unit rows, views)": lambda: group.check((pos, ori)),
        "  the same by numpy alone (no handover._fastcodec)": lambda: group.check_numpy((pos, ori)),
        "  of which position bound on the raw bytes": lambda: pos[3::4].translate(None, allowed),
        "  of which the orientation view": lambda: np.ndarray((32, 4), f4, ori),
        "  of which float64 squares": lambda: np.square(q, dtype=np.float64),
        "  of which row sums (add.reduce)": lambda: np.add.reduce(sq, axis=-1),
        "  of which deviations (subtract, dot)": lambda: np.dot(d := rs - 1.0, d),
        "  of which the position view": lambda: np.ndarray((32, 3), f4, pos),
        "check: confidence ≤ 3 (bytes translate + view)": lambda: small.check(conf),
        "build: two frozen models (no re-validation)": lambda: (
            _construct(Body, body_vals, set(b)),
            _construct(BodyFrame, frame_vals, set(obj)),
        ),
        "reference: pydantic model_validate (strict)": lambda: codec.decode_validated(
            BodyFrame, obj
        ),
        "reference: per-array ArraySpec.coerce ×3": lambda: (
            specs["position_in_camera_m"].coerce(pos),
            specs["orientation_in_camera_wxyz"].coerce(ori),
            specs["confidence"].coerce(conf),
        ),
        "reference: model_construct ×2": lambda: (
            Body.model_construct(**body_vals),
            BodyFrame.model_construct(**frame_vals),
        ),
    }


def run(seconds: float = 1.0) -> dict[str, float]:
    frame = make_body_frame()
    wire = codec.encode(frame)
    obj = codec.decode_any(wire)
    as_dict = _as_json_dict(frame)
    js = json.dumps(as_dict).encode()

    def ours() -> object:
        return codec.decode(BodyFrame, codec.encode(frame))

    def pydantic_path() -> object:
        import msgpack

        o = msgpack.unpackb(
            codec.encode(frame), raw=False, strict_map_key=True, timestamp=0, use_list=False
        )
        return codec.decode_validated(BodyFrame, o)

    def baseline() -> object:
        return _JsonFrame.model_validate(json.loads(json.dumps(_as_json_dict(frame))))

    def baseline_wire_only() -> object:
        # The JSON path without building its dicts from arrays: the most favourable to JSON.
        return _JsonFrame.model_validate(json.loads(json.dumps(as_dict)))

    compiled = fast_decode._f32_ok

    def ours_numpy() -> object:
        # the same round trip with the float32 checks in numpy (as without the extension)
        fast_decode._f32_ok = None
        try:
            return codec.decode(BodyFrame, codec.encode(frame))
        finally:
            fast_decode._f32_ok = compiled

    a = np.ones(96, dtype=np.float32)
    parts = _parts(frame)
    assert codec._fast_plan(BodyFrame) is not None and codec._fast_plan(BodyFrame)(obj)  # type: ignore[misc]
    fns: dict[str, Callable[[], object]] = {
        "numpy_small_reduction_us": a.max,
        "codec_roundtrip_us": ours,
        "codec_roundtrip_numpy_checks_us": ours_numpy,
        "pydantic_roundtrip_us": pydantic_path,
        "encode_us": lambda: codec.encode(frame),
        "decode_validate_us": lambda: codec.decode(BodyFrame, wire),
    }
    for k, v in parts.items():
        fns["part: " + k] = v
    # Every figure is the median of single calls made in turn, all in one loop: on a busy
    # machine each meets the same conditions (a best-of-N of separate loops does not).
    samples = _interleaved_ns(list(fns.values()), seconds * 0.7)
    best = {k: float(np.median(v)) / 1e3 for k, v in zip(fns, samples, strict=True)}
    # the JSON baselines (a thousand times longer) in a loop of their own
    js_fns = {"json_roundtrip_us": baseline, "json_roundtrip_wire_only_us": baseline_wire_only}
    samples = _interleaved_ns([*js_fns.values(), ours], seconds * 0.3)
    js_med = {k: float(np.median(v)) / 1e3 for k, v in zip([*js_fns, "ours"], samples, strict=True)}
    # JSON figures scaled to this loop's codec figure: the speed-up is from one loop
    for k in js_fns:
        best[k] = js_med[k] / js_med["ours"] * best["codec_roundtrip_us"]
    out = dict(best)
    out |= {
        "compiled_checks": float(compiled is not None),
        "speedup_vs_json": best["json_roundtrip_us"] / best["codec_roundtrip_us"],
        "speedup_vs_json_wire_only": best["json_roundtrip_wire_only_us"]
        / best["codec_roundtrip_us"],
        "speedup_vs_pydantic_path": best["pydantic_roundtrip_us"] / best["codec_roundtrip_us"],
        "msgpack_bytes": float(len(wire)),
        "json_bytes": float(len(js)),
        "size_ratio": len(js) / len(wire),
    }
    return out


def main(seconds: float = 2.0) -> dict[str, float]:
    r = run(seconds)
    ref = r["numpy_small_reduction_us"]
    print("codec: 32-joint BodyFrame, encode + decode + full validation")
    print(
        f"  msgpack codec      {r['codec_roundtrip_us']:7.1f} µs  (encode {r['encode_us']:.1f}, "
        f"decode+validate {r['decode_validate_us']:.1f})   target ≤ 20 µs"
    )
    print(
        f"  same, float32 checks in numpy {r['codec_roundtrip_numpy_checks_us']:7.1f} µs  "
        + (
            "(what runs without the compiled handover._fastcodec)"
            if r["compiled_checks"]
            else "(handover._fastcodec is not built: both lines are numpy)"
        )
    )
    print(
        f"  same, pydantic validation {r['pydantic_roundtrip_us']:7.1f} µs  "
        f"(the fast path is {r['speedup_vs_pydantic_path']:.1f}× faster)"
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
    print(f"  machine reference: one numpy reduction on 96 floats = {ref:.2f} µs")
    print("  the parts, each alone (µs, and in units of that reduction):")
    for k, v in r.items():
        if k.startswith("part: "):
            print(f"    {k[6:]:44} {v:7.2f}  {v / ref:5.1f}×")
    print(
        f"  round trip = {r['codec_roundtrip_us'] / ref:.1f} reductions (pydantic path "
        f"{r['pydantic_roundtrip_us'] / ref:.1f}); the ratio is what compares across machines "
        "(medians of single calls made in turn)"
    )
    return r
