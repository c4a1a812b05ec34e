"""Which tracked body is the receiver, when a sensor sees several.

Rule: among bodies whose chest is inside the robot's handover corridor (in front of the sensor,
within ``max_lateral_m`` of its optical axis and ``max_range_m`` deep), take the nearest; once
chosen, keep that body id while the tracker reports it, unless another body is nearer by
``switch_margin_m`` for ``switch_after_s`` (someone stepping between robot and receiver).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from handover.k4abt import Joint

__all__ = ["ReceiverParams", "ReceiverState", "select_receiver"]


class ReceiverParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    max_lateral_m: float = Field(default=1.0, gt=0.0)
    max_range_m: float = Field(default=3.86, gt=0.0, description="Azure Kinect NFOV range")
    switch_margin_m: float = Field(default=0.3, ge=0.0)
    switch_after_s: float = Field(default=1.0, ge=0.0)


@dataclass
class ReceiverState:
    body_id: int | None = None
    challenger_id: int | None = None
    challenger_since_s: float = 0.0


def select_receiver(
    state: ReceiverState,
    t_s: float,
    bodies: Sequence[tuple[int, NDArray[np.floating[Any]]]],
    params: ReceiverParams,
) -> int | None:
    """Index into ``bodies`` ((body_id, positions_in_camera_m (32, 3))) of the receiver."""
    candidates: list[tuple[float, int]] = []
    for i, (_bid, pos) in enumerate(bodies):
        chest = pos[Joint.SPINE_CHEST]
        # camera frame: z forward, x right, y down
        if 0.0 < chest[2] <= params.max_range_m and abs(chest[0]) <= params.max_lateral_m:
            candidates.append((float(np.linalg.norm(chest)), i))
    if not candidates:
        state.body_id = None
        state.challenger_id = None
        return None
    candidates.sort()
    nearest_d, nearest_i = candidates[0]
    current = next((c for c in candidates if bodies[c[1]][0] == state.body_id), None)
    if current is None:
        state.body_id = bodies[nearest_i][0]
        state.challenger_id = None
        return nearest_i
    cur_d, cur_i = current
    if nearest_i != cur_i and nearest_d + params.switch_margin_m < cur_d:
        nid = bodies[nearest_i][0]
        if state.challenger_id != nid:
            state.challenger_id = nid
            state.challenger_since_s = t_s
        elif t_s - state.challenger_since_s >= params.switch_after_s:
            state.body_id = nid
            state.challenger_id = None
            return nearest_i
    else:
        state.challenger_id = None
    return cur_i
