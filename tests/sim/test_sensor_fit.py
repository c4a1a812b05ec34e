"""The tracker-model fit: it recovers what it is given, and the fitted simulation stays close
to the real recordings' distributions (committed as quantile tables, no recording in them)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from handover.k4abt import NUM_JOINTS, Confidence, Joint
from handover.sim.scenario import load_scenario, load_sensor_model, with_sensor_model
from handover.sim.sensor_fit import (
    HAND_JOINTS_ALL,
    QUANTILE_LEVELS,
    TORSO_JOINTS_FIT,
    RealTrack,
    fit_tracker_noise,
    ks_distance,
    measure_pair,
    measure_track,
    quantile_table,
)

REPO = Path(__file__).resolve().parents[2]
REAL_STATS = REPO / "docs" / "results" / "sensor_fit" / "real_stats.json"


def _track(noise: np.ndarray, name: str = "t", rate: float = 30.0, conf: int = 2) -> RealTrack:
    n = noise.shape[0]
    # a fixed, well spread skeleton (not collinear: the pair's rigid fit must be determined)
    skeleton = np.random.default_rng(0).uniform(-0.4, 0.4, (NUM_JOINTS, 3))
    skeleton[:, 2] += 1.5
    base = np.tile(skeleton, (n, 1, 1))
    times = (np.arange(n) * 1e9 / rate).astype(np.int64)
    confidence = np.full((n, NUM_JOINTS), conf, dtype=np.uint8)
    return RealTrack(name, times, base + noise, confidence, True, True)


def test_the_jitter_fit_recovers_a_gaussian_scale() -> None:
    rng = np.random.default_rng(1)
    stats = measure_track(_track(rng.normal(0.0, 0.002, (6000, NUM_JOINTS, 3))))
    fit = fit_tracker_noise([stats])
    for cls in ("hands", "torso"):
        assert fit[cls].white_sigma_m == pytest.approx(0.002, rel=0.05)
        assert fit[cls].white_dof >= 20.0  # no heavier tail than a Gaussian's
        assert fit[cls].correlated_sigma_m is None and "correlated noise" in fit[cls].not_identified


def test_the_jitter_fit_finds_a_heavy_tail() -> None:
    rng = np.random.default_rng(2)
    stats = measure_track(_track(rng.standard_t(3.0, (8000, NUM_JOINTS, 3)) * 0.001))
    fit = fit_tracker_noise([stats])
    assert 2.4 <= fit["hands"].white_dof <= 4.0
    assert fit["hands"].white_sigma_m == pytest.approx(0.001, rel=0.15)


def test_low_statistics_and_slow_recordings() -> None:
    rng = np.random.default_rng(3)
    n = 3000
    t = _track(rng.normal(0.0, 0.002, (n, NUM_JOINTS, 3)), rate=15.0)
    conf = t.confidence.copy()
    hand = int(Joint.HAND_LEFT)
    conf[::10, hand] = int(Confidence.LOW)  # one frame in ten, in spells of one frame
    slow = RealTrack("slow", t.times_ns, t.positions_m, conf, True, True)
    stats = measure_track(slow)
    assert stats.classes["hands"].low_fraction == pytest.approx(
        0.1 / len(HAND_JOINTS_ALL), rel=0.01
    )
    assert stats.classes["hands"].low_run_mean_frames == pytest.approx(1.0)
    with pytest.raises(ValueError, match="need at least 100"):
        fit_tracker_noise([stats])  # 15 Hz: motion would pass for jitter, so it is not used


def test_a_pair_splits_per_joint_bias_from_scatter() -> None:
    rng = np.random.default_rng(4)
    n = 2000
    bias = np.zeros((NUM_JOINTS, 3))
    bias[list(HAND_JOINTS_ALL)] = rng.normal(0.0, 0.02, (len(HAND_JOINTS_ALL), 3))
    a = _track(rng.normal(0.0, 0.005, (n, NUM_JOINTS, 3)), "a")
    b = _track(rng.normal(0.0, 0.005, (n, NUM_JOINTS, 3)) + bias, "b")
    p = measure_pair("pair", a, b)
    assert p.frames == n and p.rotation_deg < 0.1
    true_bias = float(np.median(np.linalg.norm(bias[list(HAND_JOINTS_ALL)], axis=1)))
    assert p.bias_m["hands"] == pytest.approx(true_bias, rel=0.1)
    assert p.scatter_axis_m["hands"] == pytest.approx(0.005 * math.sqrt(2), rel=0.1)
    assert p.bias_m["torso"] < 0.002
    assert not math.isnan(p.correlation_time_s["hands"])  # white: one frame


def _common_noise(rng: np.random.Generator, n: int, rho: float, sigma: float) -> np.ndarray:
    """(n, 32, 3) noise of per-axis σ whose share ρ is common to the joints of a frame."""
    own = rng.normal(0.0, 1.0, (n, NUM_JOINTS, 3))
    common = rng.normal(0.0, 1.0, (n, 1, 3))
    return sigma * (math.sqrt(1.0 - rho) * own + math.sqrt(rho) * common)


def test_a_pair_measures_the_scatter_correlated_between_joints() -> None:
    """A common part of each frame's scatter (the body fit moving as a whole) is measured as
    the share of its variance; independent joints measure none."""
    rng = np.random.default_rng(5)
    n, rho, sigma = 3000, 0.5, 0.005
    a, b = _common_noise(rng, n, rho, sigma), _common_noise(rng, n, rho, sigma)
    p = measure_pair("pair", _track(a, "a"), _track(b, "b"))
    # the rigid fit takes a little of the common part out (six degrees of freedom per pair)
    assert p.joint_correlation["torso"] == pytest.approx(rho, abs=0.12)
    flat = measure_pair(
        "independent",
        _track(rng.normal(0.0, sigma, (n, NUM_JOINTS, 3)), "a"),
        _track(rng.normal(0.0, sigma, (n, NUM_JOINTS, 3)), "b"),
    )
    assert abs(flat.joint_correlation["torso"]) < 0.05


def test_an_outlier_on_one_axis_drops_its_whole_joint_from_the_correlation(
    recwarn: pytest.WarningsRecorder,
) -> None:
    """A flipped joint far out on one axis only: the joint-frame leaves the estimate whole, so
    the frame means stay defined on every axis (a per-axis mask made them empty: a warning, and
    NaN for the whole class on the real pairs)."""
    rng = np.random.default_rng(8)
    n, rho, sigma = 400, 0.5, 0.005
    a, b = _common_noise(rng, n, rho, sigma), _common_noise(rng, n, rho, sigma)
    torso = list(TORSO_JOINTS_FIT)
    # in 30 frames every torso joint is far out on y only: those frames keep their joints on x
    # and z and none on y, unless whole joints are dropped
    a[:30, torso, 1] += 0.5
    p = measure_pair("pair", _track(a, "a"), _track(b, "b"))
    assert math.isfinite(p.joint_correlation["torso"])
    assert p.joint_correlation["torso"] == pytest.approx(rho, abs=0.15)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_ks_distance_on_samples_and_on_quantile_tables() -> None:
    rng = np.random.default_rng(5)
    x = rng.normal(size=5000)
    y = rng.normal(size=5000)
    assert ks_distance(x, y, reference_is_quantiles=False) < 0.05
    assert ks_distance(x, y + 3.0, reference_is_quantiles=False) > 0.85
    table = quantile_table(y)
    assert len(table) == QUANTILE_LEVELS.size
    assert ks_distance(x, table, reference_is_quantiles=True) < 0.05
    assert ks_distance(x + 1.0, table, reference_is_quantiles=True) > 0.3


def test_the_packaged_fitted_model_loads_and_applies() -> None:
    tables = load_sensor_model("fitted")
    assert tables["noise"]["hands"]["correlation_order"] == 3
    sc = with_sensor_model(load_scenario("default"), "prior")
    assert all(s.noise.hands is None for s in sc.sensors)
    assert load_scenario("default").sensors[0].noise.hands is not None


@pytest.mark.slow
def test_a_simulated_pair_measures_the_joint_correlation_the_model_draws() -> None:
    """The default model's wander, measured on a simulated pair the way the real pairs were:
    each hand's joints share what the model mixes in (0.12, from the real pairs; the estimator
    reads ~0.02 high at these sizes), the torso's a little less than the body's 0.54 (the rigid
    fit between the sensors takes part of a common motion out)."""
    from handover.tools.fit_sensor import simulated_tracks

    sc = load_scenario("default")
    noise = sc.sensors[0].noise
    assert noise.hands is not None
    assert noise.hands.joint_correlation == pytest.approx(0.12)
    a, b = list(simulated_tracks(sc, 0, 30.0).values())[:2]
    rho = measure_pair("sim pair", a, b).joint_correlation
    assert 0.05 <= rho["hands"] <= 0.22, rho
    assert 0.35 <= rho["torso"] <= 0.62, rho


@pytest.mark.slow
def test_the_fitted_simulation_stays_close_to_the_real_recordings() -> None:
    """KS distances of the default scenario's simulated tracking against the committed real
    distributions. Bounds: what the fitted model reached (0.15-0.19) plus room for the shorter
    simulated session here; the frame-to-frame steps are not bounded, as they describe the
    recorded activity (a person standing up) as much as the sensor."""
    from handover.tools.fit_sensor import compare_with_simulation

    real = json.loads(REAL_STATS.read_text())["quantiles"]
    cmp = compare_with_simulation(
        real, load_scenario("default"), seconds=30.0, real_is_quantiles=True
    )
    assert cmp.ks["jerk_hands_m_s3"] <= 0.25, cmp.ks
    assert cmp.ks["jerk_torso_m_s3"] <= 0.25, cmp.ks
    assert cmp.ks["disagreement_hands_m"] <= 0.30, cmp.ks
    # and the prior model was far from them: the test can tell the difference
    prior = compare_with_simulation(
        {"jerk_hands_m_s3": real["jerk_hands_m_s3"]},
        with_sensor_model(load_scenario("default"), "prior"),
        seconds=30.0,
        real_is_quantiles=True,
    )
    assert prior.ks["jerk_hands_m_s3"] > 0.4, prior.ks
