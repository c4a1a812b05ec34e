"""Where still hands are, and whether they are still: averaging the sensors' slow wander away.

Real body tracking wanders slowly (a smooth error of ~1-2 cm per sensor with a correlation
time of about half a second, see ``scenarios/sensors/fitted.toml``): an exponential filter of a
tenth of a second passes that wander straight into the handover location, and differentiating
it makes still hands look like hands moving at several cm/s. Two estimates replace it:

* **speed**: the slope of a least-squares line through the hands' centre over the last
  ``trend_window_s`` (a line fit sees a drift over the whole window, not the wander within;
  the window is long enough that the fitted wander alone does not look like motion);
* **location**: while the hands are still (that speed below ``still_speed_m_s``), the mean of
  each hand's positions since they became still, over at most ``max_average_s``; while they
  move, the newest position (the planner's rate limit smooths the arm's motion).

``still_for_s`` says how long the current average runs, so a delivery can wait until the
location has settled. Pure: positions and times in, no clock.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from handover.spatial import FloatArray

__all__ = ["StillHands", "StillHandsParams", "build_still_hands"]


class StillHandsParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    #: The speed's line fit spans this much: over 2 s the fitted wander's apparent speed
    #: stays under the still threshold (p99 3.3 cm/s for the hands' centre); over 1 s (the
    #: value before stop 20) its p90 is 5.0 cm/s, and still hands were called moving on ~9 %
    #: of ticks (tests/planning/test_still_hands.py).
    trend_window_s: float = Field(default=2.0, gt=0.0)
    #: Slower than this the hands are still (postural sway is slower, a reach 10× faster).
    still_speed_m_s: float = Field(default=0.05, gt=0.0)
    #: The location averages at most this long (a person's hands drift on this scale).
    max_average_s: float = Field(default=3.0, gt=0.0)


class StillHands:
    """Running estimate of the hands' location and speed (module docstring)."""

    def __init__(self, params: StillHandsParams) -> None:
        self.p = params
        # the samples of the last max(trend_window_s, max_average_s), oldest first, in rows
        # [_lo, _hi) of growable arrays: the windows are then slices, not lists to rebuild
        self._t = np.empty(256)
        self._xyz = np.empty((256, 3, 3))  # left, right, their centre
        self._lo = self._hi = 0
        self._still_since_s: float | None = None
        self.speed_m_s = math.inf
        self.left_m: FloatArray | None = None
        self.right_m: FloatArray | None = None

    def reset(self) -> None:
        self._lo = self._hi = 0
        self._still_since_s = None
        self.speed_m_s = math.inf
        self.left_m = self.right_m = None

    @property
    def still(self) -> bool:
        return self._still_since_s is not None

    def still_for_s(self, t_s: float) -> float:
        """How long the hands have been still (0 while they move)."""
        return 0.0 if self._still_since_s is None else t_s - self._still_since_s

    def _append(self, t_s: float, left: FloatArray, right: FloatArray) -> None:
        if self._hi == len(self._t):
            n = self._hi - self._lo
            if n * 2 > len(self._t):  # more than half full: grow, else move to the front
                self._t = np.concatenate([self._t, np.empty(len(self._t))])
                self._xyz = np.concatenate([self._xyz, np.empty_like(self._xyz)])
            self._t[:n] = self._t[self._lo : self._hi]
            self._xyz[:n] = self._xyz[self._lo : self._hi]
            self._lo, self._hi = 0, n
        i = self._hi
        self._t[i] = t_s
        self._xyz[i, 0] = left
        self._xyz[i, 1] = right
        self._xyz[i, 2] = 0.5 * (left + right)
        self._hi += 1

    def _first(self, keep: NDArray[np.bool_]) -> int:
        """Index of the first kept sample of the buffer; ``keep`` is a suffix mask over it
        (times ascend)."""
        return self._lo + (int(np.argmax(keep)) if keep.any() else len(keep))

    def update(self, t_s: float, left_m: FloatArray, right_m: FloatArray) -> None:
        if self._hi > self._lo and t_s <= self._t[self._hi - 1]:
            return  # not newer: nothing to add
        self._append(t_s, np.asarray(left_m, float), np.asarray(right_m, float))
        horizon = max(self.p.trend_window_s, self.p.max_average_s)
        self._lo = self._first(~(t_s - self._t[self._lo : self._hi] > horizon))
        self.speed_m_s = self._trend_speed(t_s)
        if self.speed_m_s <= self.p.still_speed_m_s:
            if self._still_since_s is None:
                # average from now on: the trend window may still hold the end of a move
                self._still_since_s = t_s
        else:
            self._still_since_s = None
        last = self._xyz[self._hi - 1]
        if self._still_since_s is None:
            self.left_m, self.right_m = last[0].copy(), last[1].copy()
            return
        start = max(self._still_since_s, t_s - self.p.max_average_s)
        i = self._first(self._t[self._lo : self._hi] >= start)
        self.left_m = np.mean(self._xyz[i : self._hi, 0], axis=0)
        self.right_m = np.mean(self._xyz[i : self._hi, 1], axis=0)

    def _trend_speed(self, t_s: float) -> float:
        i = self._first(t_s - self._t[self._lo : self._hi] <= self.p.trend_window_s)
        n = self._hi - i
        if n < 3 or self._t[self._hi - 1] - self._t[i] < 0.5 * self.p.trend_window_s:
            return math.inf  # too little history to call the hands still
        t = self._t[i : self._hi].copy()
        c = self._xyz[i : self._hi, 2].copy()
        t = t - t.mean()
        slope = (t[:, None] * (c - c.mean(axis=0))).sum(axis=0) / float(np.dot(t, t))
        return float(np.linalg.norm(slope))


def build_still_hands(params: StillHandsParams | None = None) -> StillHands:
    return StillHands(params or StillHandsParams())
