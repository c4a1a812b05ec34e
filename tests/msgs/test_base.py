"""``Message.trusted``: the same message ``model_construct`` builds, without its bookkeeping."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from handover import codec
from handover.msgs import ArmTarget, BodyFrame, Health, PoseTarget
from handover.msgs.base import Message
from tests.helpers import make_frame


def _pose() -> PoseTarget:
    return PoseTarget(position_in_robot_m=[0.6, 0.2, 0.4], orientation_in_robot_wxyz=[0, 1, 0, 0])


def _cases() -> list[tuple[type[Message], dict[str, Any]]]:
    frame = make_frame(seq=7)
    health = dict(service="fusion", host="h", pid=1, started_ns=2, stamp_ns=3, status="ok",
                  loop_rate_hz=30.0)  # fmt: skip
    return [
        (BodyFrame, {k: getattr(frame, k) for k in frame.model_fields_set}),
        (
            BodyFrame,
            dict(
                sensor_id="top",
                seq=1,
                sensor_time_ns=2,
                host_time_ns=3,
                bodies_in_view=0,
                body=None,
            ),
        ),
        (Health, health),  # its dict fields come from default factories
        (Health, health | {"counters": {"received": 4}, "detail": "x"}),
        (ArmTarget, dict(seq=3, stamp_ns=4, left=_pose(), right=_pose(), mode="hold")),
    ]


@pytest.mark.parametrize("cls, fields", _cases())
def test_trusted_builds_what_model_construct_builds(
    cls: type[Message], fields: dict[str, Any]
) -> None:
    fast = cls.trusted(**dict(fields))
    ref = cls.model_construct(**cls.trusted(**dict(fields)).__dict__)
    ref_set = cls.model_construct(**dict(fields)).model_fields_set
    assert type(fast) is cls
    assert list(fast.__dict__) == list(cls.model_fields)  # every field, in field order
    assert fast.model_fields_set == ref_set
    assert fast.__pydantic_extra__ is None and fast.__pydantic_private__ is None
    assert codec.encode(fast) == codec.encode(ref)
    wire = codec.encode(fast)
    assert codec.encode(codec.decode(cls, wire)) == wire  # a receiver's decoder accepts it


def test_trusted_never_shares_a_mutable_default() -> None:
    base = dict(service="fusion", host="h", pid=1, started_ns=2, stamp_ns=3, status="ok",
                loop_rate_hz=30.0)  # fmt: skip
    a, b = Health.trusted(**dict(base)), Health.trusted(**dict(base))
    a.counters["received"] = 1
    assert b.counters == {}


def test_trusted_arrays_are_private_read_only_copies_of_the_schema_dtype() -> None:
    frame = make_frame()
    pos = np.asarray(frame.body.position_in_camera_m, dtype=np.float64).copy()  # type: ignore[union-attr]
    body = type(frame.body).trusted(  # type: ignore[arg-type]
        **(frame.body.__dict__ | {"position_in_camera_m": pos})  # type: ignore[union-attr]
    )
    pos[0, 0] = 99.0
    assert body.position_in_camera_m.dtype == np.float32
    assert body.position_in_camera_m[0, 0] != 99.0
    assert not body.position_in_camera_m.flags.writeable
