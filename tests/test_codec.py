"""Codec round trips and rejection of bad payloads."""

from __future__ import annotations

import contextlib
import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numpy.typing import NDArray
from pydantic import BaseModel

from handover import codec
from handover.k4abt import NUM_JOINTS
from handover.msgs import (
    ArmState,
    ArmTarget,
    Body,
    BodyFrame,
    FusedHands,
    HandEstimate,
    PoseTarget,
)
from tests.helpers import make_frame

finite32 = st.floats(-9.5, 9.5, allow_nan=False, width=32)
positions = hnp.arrays(np.float32, (NUM_JOINTS, 3), elements=finite32)
quats = (
    hnp.arrays(np.float64, (NUM_JOINTS, 4), elements=st.floats(-1, 1))
    .filter(lambda q: bool(np.all(np.linalg.norm(q, axis=1) > 0.1)))
    .map(lambda q: q / np.linalg.norm(q, axis=1, keepdims=True))
)
confidences = hnp.arrays(np.uint8, (NUM_JOINTS,), elements=st.integers(0, 3))
u63 = st.integers(0, 2**63 - 1)


@st.composite
def body_frames(draw: st.DrawFn) -> BodyFrame:
    body = None
    if draw(st.booleans()):
        body = Body(
            body_id=draw(st.integers(0, 2**32)),
            position_in_camera_m=draw(positions),
            orientation_in_camera_wxyz=draw(quats),
            confidence=draw(confidences),
        )
    return BodyFrame(
        sensor_id=draw(st.from_regex(r"^[a-z][a-z0-9_]{0,31}$", fullmatch=True)),
        seq=draw(u63),
        sensor_time_ns=draw(u63),
        host_time_ns=draw(u63),
        bodies_in_view=draw(st.integers(0, 10)),
        body=body,
    )


def assert_same(a: object, b: object) -> None:
    assert type(a) is type(b)
    for name in type(a).model_fields:  # type: ignore[attr-defined]
        va, vb = getattr(a, name), getattr(b, name)
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and va.shape == vb.shape
            np.testing.assert_array_equal(va, vb)
        elif isinstance(va, BaseModel):
            assert_same(va, vb)
        else:
            assert va == vb, name


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(body_frames())
def test_body_frame_round_trip(frame: BodyFrame) -> None:
    wire = codec.encode(frame)
    back = codec.decode(BodyFrame, wire)
    assert_same(frame, back)
    assert codec.encode(back) == wire  # the wire form is canonical


def _hands(n: int, w: list[float]) -> FusedHands:
    h = HandEstimate(
        position_in_robot_m=[0.7, 0.1, 0.5],
        weights=w,
        occluded=np.zeros(n, bool),
        stale=np.zeros(n, bool),
        palm_mode="down",
        valid=True,
        covariance_m2=np.eye(3) * 1e-4,
    )
    return FusedHands(
        seq=1,
        stamp_ns=10,
        host_time_ns=11,
        method="kalman",
        sensor_ids=tuple(f"s{i}" for i in range(n)),
        left=h,
        right=h,
    )


@given(st.integers(1, 16))
def test_fused_hands_any_number_of_sensors(n: int) -> None:
    msg = _hands(n, [0.5] * n)
    assert_same(msg, codec.decode(FusedHands, codec.encode(msg)))


def test_fused_hands_rejects_mismatched_sensor_arrays() -> None:
    good = codec.decode_any(codec.encode(_hands(2, [0.5, 0.5])))
    good["sensor_ids"] = ["a", "b", "c"]
    with pytest.raises(codec.SchemaMismatch, match="per-sensor"):
        codec.decode(FusedHands, msgpack.packb(good))


def _wire(frame: BodyFrame) -> dict:  # type: ignore[type-arg]
    return codec.decode_any(codec.encode(frame))


def _body_bytes(field: str, arr: np.ndarray) -> bytes:
    d = _wire(make_frame())
    d["body"][field] = arr.tobytes()
    return msgpack.packb(d)


@pytest.mark.parametrize(
    ("payload", "error", "match"),
    [
        (b"", codec.MalformedPayload, "not msgpack"),
        (b"\xc1", codec.MalformedPayload, "not msgpack"),
        (msgpack.packb([1, 2, 3]), codec.MalformedPayload, "map"),
        (msgpack.packb({"schema_version": 2}), codec.UnsupportedVersion, "version 2"),
        (msgpack.packb({"seq": 1}), codec.UnsupportedVersion, "None"),
        (b"\x00" * (codec.MAX_PAYLOAD_BYTES + 1), codec.PayloadTooLarge, "exceeds"),
    ],
)
def test_rejects_malformed(payload: bytes, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        codec.decode(BodyFrame, payload)


def _mutate(**changes: object) -> bytes:
    d = _wire(make_frame())
    for k, v in changes.items():
        if k.startswith("body."):
            d["body"][k[5:]] = v
        else:
            d[k] = v
    return msgpack.packb(d)


nan_pos = np.zeros((NUM_JOINTS, 3), np.float32)
nan_pos[5, 1] = np.nan
inf_pos = np.zeros((NUM_JOINTS, 3), np.float32)
inf_pos[0, 0] = np.inf
far_pos = np.zeros((NUM_JOINTS, 3), np.float32)
far_pos[3, 2] = 11.0
bad_quat = np.tile(np.array([1, 0, 0, 0], np.float32), (NUM_JOINTS, 1))
bad_quat[7] = [0.5, 0, 0, 0]


@pytest.mark.parametrize(
    ("payload", "where"),
    [
        (_mutate(seq="1"), "seq"),  # wrong type: no lax coercion from strings
        (_mutate(seq=-1), "seq"),
        (_mutate(seq=True), "seq"),
        (_mutate(seq=1.5), "seq"),
        (_mutate(sensor_id="Top!"), "sensor_id"),
        (_mutate(extra_field=1), "extra_field"),
        (_mutate(**{"body.position_in_camera_m": nan_pos.tobytes()}), "position"),
        (_mutate(**{"body.position_in_camera_m": inf_pos.tobytes()}), "position"),
        (_mutate(**{"body.position_in_camera_m": far_pos.tobytes()}), "position"),
        (_mutate(**{"body.position_in_camera_m": nan_pos[:5].tobytes()}), "position"),
        (_mutate(**{"body.position_in_camera_m": b"abc"}), "position"),
        (_mutate(**{"body.position_in_camera_m": "not bytes"}), "position"),
        (_mutate(**{"body.orientation_in_camera_wxyz": bad_quat.tobytes()}), "orientation"),
        (_mutate(**{"body.confidence": bytes([4] * NUM_JOINTS)}), "confidence"),
        (_mutate(**{"body.confidence": bytes([1] * 31)}), "confidence"),
        (_mutate(body={"body_id": 1}), "body"),
    ],
)
def test_rejects_bad_fields(payload: bytes, where: str) -> None:
    with pytest.raises(codec.SchemaMismatch, match=where):
        codec.decode(BodyFrame, payload)


@settings(max_examples=500)
@given(st.binary(max_size=2000))
def test_random_bytes_never_escape_as_other_errors(data: bytes) -> None:
    with contextlib.suppress(codec.DecodeError):  # any other exception fails the test
        codec.decode(BodyFrame, data)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_flipped_bytes_either_decode_valid_or_raise_decode_error(data: st.DataObject) -> None:
    wire = bytearray(codec.encode(make_frame()))
    for _ in range(data.draw(st.integers(1, 5))):
        i = data.draw(st.integers(0, len(wire) - 1))
        wire[i] = data.draw(st.integers(0, 255))
    try:
        msg = codec.decode(BodyFrame, bytes(wire))
    except codec.DecodeError:
        return
    if msg.body is not None:  # anything that decodes is fully valid
        assert np.isfinite(msg.body.position_in_camera_m).all()
        assert float(np.abs(msg.body.position_in_camera_m).max()) <= 10.0
        assert int(msg.body.confidence.max()) <= 3


def test_arrays_are_read_only_and_private() -> None:
    src = np.zeros((NUM_JOINTS, 3))
    f = make_frame()
    b = Body(
        body_id=1,
        position_in_camera_m=src,
        orientation_in_camera_wxyz=f.body.orientation_in_camera_wxyz,  # type: ignore[union-attr]
        confidence=np.zeros(NUM_JOINTS, np.uint8),
    )
    src[0, 0] = 5.0
    assert b.position_in_camera_m[0, 0] == 0.0
    with pytest.raises(ValueError):
        b.position_in_camera_m[0, 0] = 1.0
    decoded = codec.decode(BodyFrame, codec.encode(f))
    with pytest.raises(ValueError):
        decoded.body.position_in_camera_m[0, 0] = 1.0  # type: ignore[union-attr]


def test_constructing_invalid_messages_fails() -> None:
    with pytest.raises(ValueError, match="shape"):
        PoseTarget(position_in_robot_m=[1, 2], orientation_in_robot_wxyz=[1, 0, 0, 0])
    with pytest.raises(ValueError, match="unit"):
        PoseTarget(position_in_robot_m=[1, 2, 3], orientation_in_robot_wxyz=[2, 0, 0, 0])
    with pytest.raises(ValueError, match="NaN"):
        PoseTarget(position_in_robot_m=[math.nan, 0, 0], orientation_in_robot_wxyz=[1, 0, 0, 0])


def test_arm_messages_round_trip() -> None:
    p = PoseTarget(position_in_robot_m=[0.6, 0.2, 0.4], orientation_in_robot_wxyz=[0, 1, 0, 0])
    t = ArmTarget(seq=3, stamp_ns=5, left=p, right=p, leader="right", gripper_left_closed=False)
    assert_same(t, codec.decode(ArmTarget, codec.encode(t)))
    from handover.msgs import ArmSideState

    side = ArmSideState(
        pose=p, target=p, position_error_m=0.01, orientation_error_rad=0.02, gripper_closed=True
    )
    s = ArmState(
        seq=1,
        stamp_ns=2,
        status="ok",
        q_rad=np.zeros(14),
        dq_rad_s=np.zeros(14),
        tau_nm=np.zeros(14),
        left=side,
        right=side,
        leader="left",
        safety_counts={"jump": 2},
    )
    assert_same(s, codec.decode(ArmState, codec.encode(s)))


def test_json_form_is_plain() -> None:
    import json

    text = codec.to_json_bytes(make_frame())
    obj = json.loads(text)
    assert len(obj["body"]["position_in_camera_m"]) == NUM_JOINTS
    assert BodyFrame.model_validate(obj).seq == 0


# -- the fast decoder accepts only what pydantic accepts, as the same message -----------------

_ODD = [
    None, True, False, -1, 0, 1, 3, 4, 2**63 - 1, 2**63, 1.5, math.nan, "", "top", "top\n",
    "Top!", "a" * 40, b"", b"\x00" * 4, [1, 2], {"a": 1}, "track", "hold", "left", "right",
]  # fmt: skip


def _odd_arrays(n32: int) -> list[object]:
    q = np.tile(np.array([1, 0, 0, 0], np.float32), (NUM_JOINTS, 1))
    near = q.copy()
    near[3] = [0.9995, 0, 0, 0]  # within the unit tolerance
    off = q.copy()
    off[3] = [0.997, 0, 0, 0]  # outside it
    # just outside and just inside the unit tolerance: sum of squared deviations vs (2e-3)²
    q_out = q.copy()
    q_out[5] = [0.9989, 0, 0, 0]  # |q|² - 1 ≈ -2.2e-3
    q_in = q.copy()
    q_in[5] = [0.99905, 0, 0, 0]  # ≈ -1.9e-3
    edge = np.zeros((NUM_JOINTS, 3), np.float32)
    edge[0, 0] = 10.0  # exactly the bound
    over = edge.copy()
    over[0, 0] = np.nextafter(np.float32(10.0), np.float32(11.0))
    big = np.zeros(n32, np.float32)
    big[-1] = 3e38
    return [
        q.tobytes(), near.tobytes(), off.tobytes(), q_out.tobytes(), q_in.tobytes(),
        edge.tobytes(), over.tobytes(),
        big.tobytes(), nan_pos.tobytes(), inf_pos.tobytes(), bytes(NUM_JOINTS), bytes([3] * 32),
        bytes([4] * 32), bytes(n32 * 4 + 1), bytearray(NUM_JOINTS),
    ]  # fmt: skip


def _corrupt(d: dict, data: st.DataObject) -> dict:  # type: ignore[type-arg]
    """A copy of an unpacked payload with a few fields (nested too) removed, added or set to
    odd values."""
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}
    for _ in range(data.draw(st.integers(1, 3))):
        target = d
        nested = [k for k, v in d.items() if isinstance(v, dict)]
        if nested and data.draw(st.booleans()):
            target = d[data.draw(st.sampled_from(nested))]
        keys = sorted(target)
        op = data.draw(st.sampled_from(["set", "set", "set", "del", "add"]))
        if op == "del" and keys:
            del target[data.draw(st.sampled_from(keys))]
        elif op == "add":
            target[data.draw(st.sampled_from(["extra", "seq", "body", "stamp_ns"]))] = 1
        elif keys:
            pool = _ODD + _odd_arrays(NUM_JOINTS * 4)
            target[data.draw(st.sampled_from(keys))] = data.draw(st.sampled_from(pool))
    return d


def _reference(cls: type, obj: dict) -> object | None:  # type: ignore[type-arg]
    try:
        return codec.decode_validated(cls, obj)
    except codec.DecodeError:
        return None


def _pose() -> PoseTarget:
    return PoseTarget(position_in_robot_m=[0.6, 0.2, 0.4], orientation_in_robot_wxyz=[0, 1, 0, 0])


def _check_fast_against_pydantic(cls: type, obj: dict) -> bool:  # type: ignore[type-arg]
    """Whatever the plan accepts, pydantic accepts as the same message; True if accepted."""
    from handover.fast_decode import build_plan

    plan = build_plan(cls)
    assert plan is not None
    fast = plan(obj)
    if fast is None:
        return False  # pydantic decides (and raises when the payload is bad)
    ref = _reference(cls, obj)
    assert ref is not None, f"fast path accepted what pydantic rejects: {obj!r}"
    assert_same(fast, ref)
    assert fast.model_fields_set == ref.model_fields_set  # type: ignore[attr-defined]
    assert codec.encode(fast) == codec.encode(ref)  # type: ignore[arg-type]
    for m in (fast, getattr(fast, "body", None)):
        for name in getattr(type(m), "array_fields", ()):
            a = getattr(m, name)
            if isinstance(a, np.ndarray):
                assert not a.flags.writeable
    return True


@pytest.fixture(params=["compiled", "numpy"])
def array_checks(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """The fast decoder's float32 checks by the compiled module, then by numpy alone."""
    from handover import fast_decode

    if request.param == "compiled":
        if not fast_decode.compiled_checks():
            pytest.skip("handover._fastcodec is not built (the install's C++ build failed)")
    else:
        monkeypatch.setattr(fast_decode, "_f32_ok", None)
    return str(request.param)


def test_every_single_odd_value_in_every_field(array_checks: str) -> None:
    """Each field of a body frame and an arm target (nested ones too), removed, or set to each
    odd value in turn: the fast path never accepts what pydantic rejects."""
    cases = [
        (BodyFrame, codec.decode_any(codec.encode(make_frame()))),
        (ArmTarget, codec.decode_any(codec.encode(ArmTarget(seq=3, stamp_ns=4, left=_pose(),
                                                            right=_pose(), mode="hold")))),
    ]  # fmt: skip
    accepted = rejected = 0
    for cls, good in cases:
        assert _check_fast_against_pydantic(cls, good)
        paths = [(k,) for k in good] + [
            (k, j) for k, v in good.items() if isinstance(v, dict) for j in v
        ]
        for path in paths:
            for value in [*_ODD, *_odd_arrays(NUM_JOINTS * 4), "DELETE"]:
                obj = {k: (dict(v) if isinstance(v, dict) else v) for k, v in good.items()}
                node = obj if len(path) == 1 else obj[path[0]]
                if value == "DELETE":
                    del node[path[-1]]
                else:
                    node[path[-1]] = value
                if _check_fast_against_pydantic(cls, obj):
                    accepted += 1
                else:
                    rejected += 1
    assert accepted > 20 and rejected > 500  # both sides of the line were exercised


@settings(
    max_examples=600,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(st.data())
def test_the_fast_path_accepts_only_what_pydantic_accepts(
    array_checks: str, data: st.DataObject
) -> None:
    msg = data.draw(
        st.one_of(
            body_frames(),
            st.just(ArmTarget(seq=3, stamp_ns=4, left=_pose(), right=_pose(), mode="hold")),
        )
    )
    obj = codec.decode_any(codec.encode(msg))
    corrupt = data.draw(st.booleans())
    if corrupt:
        obj = _corrupt(obj, data)
    accepted = _check_fast_against_pydantic(type(msg), obj)
    # every valid message takes the fast path, but for positions of 8 m or more (past the
    # Kinect's range), which numpy's raw-byte bound check leaves to pydantic
    far = (
        array_checks == "numpy"
        and isinstance(msg, BodyFrame)
        and msg.body is not None
        and (float(np.abs(msg.body.position_in_camera_m).max()) >= 8.0)
    )
    assert accepted or corrupt or far


def _coerce_accepts(spec: object, raw: bytes) -> bool:
    try:
        spec.coerce(raw)  # type: ignore[attr-defined]
    except ValueError:
        return False
    return True


def _sequential_dev_sq(raw: bytes) -> float:
    """The compiled check's sum, in its order: each row's squares left to right, then the
    deviations' squares one by one."""
    total = 0.0
    for row in np.frombuffer(raw, np.float32).reshape(-1, 4).astype(np.float64):
        r = 0.0
        for x in row:
            r += x * x
        total += (r - 1.0) * (r - 1.0)
    return total


def _near_limit_orientations(tol: float, scales: NDArray[np.float64]) -> list[bytes]:
    """Unit-quaternion rows stretched so the sum of squared deviations is ``scale²`` times
    the limit (float32 rounding moves it by ~1e-7 of itself)."""
    rng = np.random.default_rng(7)
    out = []
    for scale in scales:
        q = rng.normal(size=(NUM_JOINTS, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        dev = 2 * tol / math.sqrt(NUM_JOINTS) * scale * rng.choice([-1, 1], NUM_JOINTS)
        out.append((q * np.sqrt(1 + dev)[:, None]).astype(np.float32).tobytes())
    return out


def test_the_compiled_array_check_is_coerces_less_a_sliver_at_the_unit_tolerance() -> None:
    """Orientations whose sum of squared deviations sweeps across (2 tol)², and positions
    across the bound with NaN and infinities at the first, a middle and the last place:
    whatever the compiled check accepts, coerce accepts; the unit rows' boundary is the limit
    less 1e-9 of it, exactly (so the margin against numpy's order of summation is there)."""
    from handover import fast_decode

    if not fast_decode.compiled_checks():
        pytest.skip("handover._fastcodec is not built (the install's C++ build failed)")
    f32_ok = fast_decode._f32_ok
    assert f32_ok is not None
    specs = Body.array_specs
    ori, pos = specs["orientation_in_camera_wxyz"], specs["position_in_camera_m"]
    group = fast_decode._F32Group([("p", pos), ("o", ori)])
    (bound, p_rows, _), (o_bound, row_len, limit) = group.compiled
    assert (bound, p_rows) == (pos.bound, 0) and math.isnan(o_bound) and row_len == 4
    assert limit == (2 * ori.unit_tol) ** 2  # the very number coerce compares with
    # against coerce, at the spec's own limit: coarse across it, then within ~2e-6 of it
    scales = np.concatenate([np.linspace(0.9, 1.1, 201), np.linspace(1 - 1e-6, 1 + 1e-6, 600)])
    both = refused = 0
    for raw in _near_limit_orientations(ori.unit_tol, scales):
        fast, ref = f32_ok(raw, o_bound, row_len, limit), _coerce_accepts(ori, raw)
        assert not fast or ref
        both += fast and ref
        refused += ref and not fast
    assert 300 < both < 600  # the accepting side was exercised as well as the refusing one
    assert refused <= 2  # only within the 1e-9 sliver
    # the boundary itself: a limit that puts each payload's own sum a hair (1e-13) inside
    # the margin is accepted, a hair outside refused (without the margin both would pass)
    margin = 1 - 1e-9
    for raw in _near_limit_orientations(ori.unit_tol, np.linspace(0.5, 1.0, 50)):
        s = _sequential_dev_sq(raw)
        assert f32_ok(raw, math.nan, 4, s / margin * (1 + 1e-13))
        assert not f32_ok(raw, math.nan, 4, s / margin * (1 - 1e-13))
    # the bound, exactly: 10 m passes, the next float32, NaN and ±inf anywhere do not
    nxt = np.nextafter(np.float32(10), np.float32(11))
    for value in (10.0, -10.0, -0.0, nxt, -nxt, np.nan, np.inf, -np.inf):
        for i in (0, 17, NUM_JOINTS * 3 - 1):
            p = np.zeros(NUM_JOINTS * 3, np.float32)
            p[i] = value
            raw = p.tobytes()
            fast = f32_ok(raw, bound, p_rows, 0.0)
            assert fast == _coerce_accepts(pos, raw) == (abs(float(p[i])) <= 10.0), (value, i)
    q = np.tile(np.array([1, 0, 0, 0], np.float32), (NUM_JOINTS, 1))
    for bad in (np.nan, np.inf, -np.inf, 2.0):
        for row, col in ((0, 0), (9, 2), (NUM_JOINTS - 1, 3)):
            q2 = q.copy()
            q2[row, col] = bad
            assert not f32_ok(q2.tobytes(), o_bound, row_len, limit), (bad, row, col)
    assert not f32_ok(b"\0" * 7, math.nan, 0, 0.0)  # not whole float32s
    assert not f32_ok(b"\0" * 12, math.nan, 4, limit)  # not whole rows


def test_the_fast_path_serves_the_body_frame_and_leaves_validators_to_pydantic() -> None:
    from handover.fast_decode import build_plan

    assert build_plan(BodyFrame) is not None and build_plan(ArmTarget) is not None
    # a model validator (per-sensor lengths) or a dict field: pydantic's job only
    assert build_plan(FusedHands) is None and build_plan(ArmState) is None
    frame = make_frame()
    wire = codec.encode(frame)
    obj = codec.decode_any(wire)
    assert build_plan(BodyFrame)(obj) is not None  # type: ignore[misc]
    back = codec.decode(BodyFrame, wire)
    assert back.model_dump(mode="json") == frame.model_dump(mode="json")
    assert_same(back, codec.decode_validated(BodyFrame, obj))


def test_logs_without_the_stage_stamps_decode_with_zero() -> None:
    """FusedHands.published_ns and ArmTarget.source_recv_ns / published_ns came later: a
    payload (a log) without them still decodes, with 0."""
    old = codec.decode_any(codec.encode(_hands(2, [0.5, 0.5])))
    del old["published_ns"]
    assert codec.decode(FusedHands, msgpack.packb(old)).published_ns == 0
    t = codec.decode_any(codec.encode(ArmTarget(seq=1, stamp_ns=2, left=_pose(), right=_pose())))
    del t["source_recv_ns"], t["published_ns"]
    back = codec.decode(ArmTarget, msgpack.packb(t))
    assert (back.source_recv_ns, back.published_ns, back.source_stamp_ns) == (0, 0, 0)


def test_without_the_compiled_module_the_numpy_checks_run(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    import handover
    from handover import fast_decode

    monkeypatch.setitem(sys.modules, "handover._fastcodec", None)  # as when it was not built
    monkeypatch.delattr(handover, "_fastcodec", raising=False)
    assert fast_decode._compiled_check() is None
    monkeypatch.setattr(fast_decode, "_f32_ok", fast_decode._compiled_check())
    assert not fast_decode.compiled_checks()
    frame = make_frame()
    wire = codec.encode(frame)
    plan = fast_decode.build_plan(BodyFrame)
    assert plan is not None and plan(codec.decode_any(wire)) is not None  # the fast path took it
    back = codec.decode(BodyFrame, wire)
    assert back.model_dump(mode="json") == frame.model_dump(mode="json")


def test_a_nan_bound_gets_no_fast_check() -> None:
    """coerce rejects every array against a NaN bound; the compiled check reads NaN as "no
    bound", so such a spec must stay with coerce (none of ours has one)."""
    from handover.fast_decode import fusable
    from handover.msgs.base import ArraySpec

    assert fusable(ArraySpec("float32", (4, 3), bound=10.0))
    assert not fusable(ArraySpec("float32", (4, 3), bound=math.nan))
    assert not fusable(ArraySpec("float32", (4, 4), bound=math.nan, unit_rows=True))


def test_the_compiled_checks_are_built_whenever_the_compiled_arm_step_is() -> None:
    """The two modules come from one build step (CMakeLists.txt): where the arm step was
    built, a missing codec module is a broken build, not a machine without a compiler, and
    the skips of the compiled-check tests above would hide it."""
    import importlib.util
    import sys

    from handover import fast_decode

    if importlib.util.find_spec("handover._fastarm") is None:
        pytest.skip("neither compiled module is built (the install's C++ build failed)")
    assert sys.byteorder != "little" or fast_decode.compiled_checks()
