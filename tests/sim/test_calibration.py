"""The calibration a simulated fusion is given, and the residual model it carries.

The residual model is derived from the scenario's sensor model; these tests hold it against
what the simulated sensors do (the estimator of ``handover calibrate sensors`` on a session)
and against the drift test it feeds.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from handover.msgs import BodyFrame, Calibration
from handover.perception.calibration import solve_sensor_to_sensor
from handover.perception.calibration.residual import build_residual_model
from handover.perception.fusion import FusionEngine, FusionParams
from handover.sim.calibration import (
    BIAS_SIGMA_FLOOR_M,
    SCATTER_SIGMA_FLOOR_M,
    build_sim_calibration,
    build_sim_residual_model,
)
from handover.sim.scenario import Scenario, load_scenario, with_sensor_model
from handover.sim.sessions import simulate_tracking_session
from handover.sim.world import World
from handover.tools.calibrate import _track

#: The spec-sheet tracker model (wander 10 mm, constant error up to 11 mm): the one the
#: multi-host cell runs, and the one the drift test's priors (fitted model) do not describe.
PRIOR = with_sensor_model(load_scenario("default"), "prior")
FITTED = load_scenario("default")


@cache
def _session(model: str, seed: int, seconds: float) -> dict[str, list[BodyFrame]]:
    return simulate_tracking_session(PRIOR if model == "prior" else FITTED, seed, seconds)


def test_only_the_non_reference_sensors_carry_a_residual_model() -> None:
    cal = build_sim_calibration(FITTED, np.random.default_rng(0))
    assert cal.reference_sensor == "top"
    assert cal.for_sensor("top").residual is None
    r = cal.for_sensor("bottom").residual
    assert r is not None and r.n_frames == 0  # derived, not measured
    assert not np.asarray(r.mean_in_reference_m).any()  # no mean is known to subtract


def test_the_residual_model_follows_the_sensor_model() -> None:
    fitted = build_sim_residual_model(*FITTED.sensors)
    prior = build_sim_residual_model(*PRIOR.sensors)
    # the spec-sheet model wanders twice as far and has an 11 mm constant error
    assert prior.sigma_m > 1.8 * fitted.sigma_m
    assert prior.bias_sigma_m > fitted.bias_sigma_m >= BIAS_SIGMA_FLOOR_M
    # the fitted model: √2 × (4.7 mm wander ⊕ Student-t jitter) ≈ 7 mm, the drift test's prior
    assert fitted.sigma_m == pytest.approx(0.007, abs=0.0005)
    # the spec-sheet model: √2 × √(10² + 3²) mm
    assert prior.sigma_m == pytest.approx(math.sqrt(2.0) * math.hypot(0.010, 0.003), rel=1e-9)


@pytest.mark.parametrize("model", ["prior", "fitted"])
def test_the_residual_model_matches_what_calibration_measures_on_a_session(model: str) -> None:
    """``handover calibrate sensors``'s estimator on a simulated session: the scatter and its
    correlation between joints are what the derived model says; the per-joint means it finds
    (after its own fit took the rigid part) are inside the derived allowance."""
    frames = _session(model, 3, 40.0)
    ref, other = (_track(frames[s], use_host_time=True) for s in ("top", "bottom"))
    fit = solve_sensor_to_sensor(ref, other, max_time_offset_ns=30_000_000)
    measured = build_residual_model(ref, other, fit)
    derived = build_sim_residual_model(*(PRIOR if model == "prior" else FITTED).sensors)
    assert measured.sigma_m == pytest.approx(derived.sigma_m, rel=0.25), (measured, derived)
    # the wander's common part between joints (fitted: 0.54 of it, as the real pairs; the
    # spec-sheet model has none)
    assert measured.joint_correlation == pytest.approx(derived.joint_correlation, abs=0.15), (
        measured.joint_correlation,
        derived.joint_correlation,
    )
    means_rms = float(np.sqrt(np.mean(np.square(measured.mean_in_reference_m))))
    assert means_rms < 1.3 * derived.bias_sigma_m, (means_rms, derived.bias_sigma_m)


def _drift_run(
    sc: Scenario, cal: Calibration, frames: dict[str, list[BodyFrame]]
) -> tuple[list[str], float, float, int]:
    eng = FusionEngine(sc.sensor_ids, cal, FusionParams(method="weighted"))
    rows = sorted((f.host_time_ns, sid, f) for sid, fs in frames.items() for f in fs)
    top_stat, evaluated = 0.0, 0
    for t, _, f in rows:
        eng.on_frame(f, t + 2_000_000)
        st = eng.drift_states()[0]
        top_stat = max(top_stat, st.statistic)
        evaluated += st.n_frames > 0
    kinds: list[str] = [e.kind for e in eng.take_events()]
    return kinds, top_stat, st.threshold, evaluated


def test_the_spec_sheet_model_undisturbed_is_not_flagged_as_drift() -> None:
    """60 s of undisturbed tracking with the spec-sheet model: the drift test, given the
    residual model of these sensors, stays well under its threshold; with the fitted model's
    priors instead (a calibration without a residual model) the same session is flagged: what
    the multi-host cell did until the simulated calibration carried the model."""
    frames = _session("prior", 1, 60.0)
    cal = build_sim_calibration(PRIOR, World(PRIOR, 1, 1).rng_calibration)
    kinds, top_stat, threshold, evaluated = _drift_run(PRIOR, cal, frames)
    assert evaluated > 1000  # the test had full windows most of the session
    assert "flagged" not in kinds and top_stat < 0.7 * threshold, (kinds, top_stat)
    bare = cal.model_copy(
        update={"sensors": tuple(s.model_copy(update={"residual": None}) for s in cal.sensors)}
    )
    kinds, top_stat, threshold, _ = _drift_run(PRIOR, bare, frames)
    assert "flagged" in kinds and top_stat > threshold


def test_a_residual_model_is_derived_for_any_sensor_model_file(tmp_path: Path) -> None:
    """A sensor with no wander and no jitter still gets a valid model (σ > 0 is required)."""
    quiet = tmp_path / "quiet.toml"
    quiet.write_text(
        "[noise]\nwhite_sigma_m = 0.0\ncorrelated_sigma_m = 0.0\ncorrelation_time_s = 0.5\n"
        "systematic_const_m = 0.0\nsystematic_fraction = 0.0\n"
    )
    sc = with_sensor_model(FITTED, str(quiet))
    r = build_sim_residual_model(*sc.sensors)
    assert r.sigma_m == SCATTER_SIGMA_FLOOR_M and r.bias_sigma_m == BIAS_SIGMA_FLOOR_M
