"""The still-hands test against the fitted real tracker's wander: still hands must look still.

A hand held still, seen through the fitted model's smooth wander (``scenarios/sensors/
fitted.toml``: 16.4 mm per axis, correlation time 0.5 s, a cascade of three lags), has an
apparent speed from the line fit alone. Over a 1 s window that speed exceeds the 5 cm/s still
threshold on ~10 % of ticks (p90 5.0 cm/s for the hands' centre), so the still-hands average
restarted 1-7 times per handover and every delivery went out on a 1 s average; over 2 s its
p99 is 3.3 cm/s. The default window is chosen from that, and this test holds it there.
"""

from __future__ import annotations

import tomllib
from importlib import resources

import numpy as np

from handover.planning.still_hands import StillHands, StillHandsParams

RATE_HZ = 30.0


def _fitted_hand_wander() -> tuple[float, float]:
    text = resources.files("handover.scenarios").joinpath("sensors/fitted.toml").read_text()
    hands = tomllib.loads(text)["noise"]["hands"]
    return float(hands["correlated_sigma_m"]), float(hands["correlation_time_s"])


def _smooth_wander(rng: np.random.Generator, n: int, sigma: float, tau: float) -> np.ndarray:
    """(n, 3) the sensor model's smooth wander: three first-order lags of tau/3 on white noise,
    scaled to a stationary std of ``sigma`` per axis."""
    a = np.exp(-1.0 / RATE_HZ / (tau / 3.0))
    warm = int(20 * tau * RATE_HZ)
    w = rng.normal(size=(n + warm, 3))
    lags = np.zeros((3, 3))
    out = np.empty((n + warm, 3))
    for k in range(n + warm):
        lags[0] = a * lags[0] + (1 - a) * w[k]
        lags[1] = a * lags[1] + (1 - a) * lags[0]
        lags[2] = a * lags[2] + (1 - a) * lags[1]
        out[k] = lags[2]
    out = out[warm:]
    # the cascade's stationary std, from its own long run
    return out / out.std(axis=0) * sigma  # type: ignore[no-any-return]


def _still_fraction(params: StillHandsParams, seconds: float = 240.0) -> tuple[float, int]:
    sigma, tau = _fitted_hand_wander()
    rng = np.random.default_rng(7)
    n = int(seconds * RATE_HZ)
    left = np.array([0.6, 0.15, 0.3]) + _smooth_wander(rng, n, sigma, tau)
    right = np.array([0.6, -0.15, 0.3]) + _smooth_wander(rng, n, sigma, tau)
    sh = StillHands(params)
    still, restarts = [], 0
    for k in range(n):
        was = sh.still
        sh.update(k / RATE_HZ, left[k], right[k])
        restarts += was and not sh.still
        still.append(sh.still)
    skip = int(params.trend_window_s * RATE_HZ)  # the first window cannot call them still
    return float(np.mean(still[skip:])), restarts


def test_still_hands_look_still_through_the_fitted_wander() -> None:
    frac, restarts = _still_fraction(StillHandsParams())
    assert frac > 0.98, frac
    assert restarts <= 4  # in four minutes


def test_a_one_second_window_calls_the_same_still_hands_moving() -> None:
    """The window before the fitted model: the same hands flip to "moving" again and again."""
    frac, restarts = _still_fraction(StillHandsParams(trend_window_s=1.0))
    assert frac < 0.97 and restarts > 10, (frac, restarts)
