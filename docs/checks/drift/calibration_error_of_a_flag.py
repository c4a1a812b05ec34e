"""How far a session's installed calibration was from the truth, and how far the refinement left it.

    .venv/bin/python docs/checks/drift/calibration_error_of_a_flag.py SEED [MINUTES]

For an undisturbed session of ``detection.py --no-knocks`` (the same session, calibration and
fusion settings): the bottom sensor's pose relative to the top one, as installed (the true
mounts plus the simulation's drawn calibration error) and after the fusion's online refinement
(``refine.mode = "apply"``), each against the true relative pose. Tells a flag on a calibration
that really was off (a large draw from the promise) from one on noise.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial.transform import Rotation

from handover.msgs import Calibration
from handover.perception.fusion import FusionEngine, FusionParams
from handover.perception.refine import RefineParams
from handover.sim.calibration import build_sim_calibration
from handover.sim.scenario import Scenario, load_scenario
from handover.sim.sensor_model import camera_rotation_in_base
from handover.sim.sessions import simulate_tracking_session
from handover.sim.world import World


def relative_error(sc: Scenario, cal: Calibration) -> tuple[float, float]:
    """(degrees, metres) between the calibrated and the true top → bottom pose."""
    true = {
        s.sensor_id: (
            camera_rotation_in_base(s.pitch_deg, s.yaw_deg),
            np.array(s.position_in_robot_m),
        )
        for s in sc.sensors
    }
    calibrated = {}
    for s in cal.sensors:
        w, x, y, z = s.orientation_in_robot_wxyz
        calibrated[s.sensor_id] = (
            Rotation.from_quat([x, y, z, w]).as_matrix(),
            np.asarray(s.position_in_robot_m),
        )

    def bottom_in_top(d: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        (Rt, pt), (Rb, pb) = d["top"], d["bottom"]
        return Rt.T @ Rb, Rt.T @ (pb - pt)

    R_true, p_true = bottom_in_top(true)
    R_cal, p_cal = bottom_in_top(calibrated)
    angle = float(np.degrees(Rotation.from_matrix(R_true.T @ R_cal).magnitude()))
    return angle, float(np.linalg.norm(p_true - p_cal))


def main() -> None:
    seed = int(sys.argv[1])
    minutes = float(sys.argv[2]) if len(sys.argv) > 2 else 9.0
    sc = load_scenario("default")
    frames = simulate_tracking_session(sc, seed, minutes * 60.0)
    cal = build_sim_calibration(sc, World(sc, 1, seed).rng_calibration)
    deg, m = relative_error(sc, cal)
    print(f"seed {seed}: installed calibration, top -> bottom: {deg:.2f} deg, {m * 1e3:.1f} mm off")
    eng = FusionEngine(
        sc.sensor_ids, cal, FusionParams(method="weighted", refine=RefineParams(mode="apply"))
    )
    for t, _, f in sorted((f.host_time_ns, sid, f) for sid, fs in frames.items() for f in fs):
        eng.on_frame(f, t + 2_000_000)
    deg, m = relative_error(sc, eng.calibration)
    kinds = [e.kind for e in eng.take_events()]
    print(
        f"seed {seed}: after {minutes:g} min with refinement applied: {deg:.2f} deg, {m * 1e3:.1f} mm off"
    )
    print(f"seed {seed}: events {kinds}")


if __name__ == "__main__":
    main()
