"""Detection delay and false alarms of the drift test on simulated tracking sessions.

A receiver moves freely in front of the robot (``simulate_tracking_session``, the default
scenario's sensor model) for ``--minutes``; the bottom (non-reference) sensor is knocked by
5 cm / 3° (random directions) every ``--every`` s from ``--first`` s on; the fusion runs with
online refinement applied, so each knock is flagged, refined and cleared before the next.
Prints each knock's delay to the flag and to the clearing, and every flag not within
``--grace`` s after a knock (a false alarm), over the undisturbed time (outside
[knock, clear + 2 s]).

    .venv/bin/python docs/checks/drift/detection.py --minutes 4 --seeds 1,2

``--measured-model S`` installs what ``handover calibrate sensors`` would: the bottom sensor fitted
on an undisturbed S-second calibration session of its own (another seed), with the residual model
and the fit's promise measured on it, instead of the simulated calibration with the priors.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial.transform import Rotation

from handover.msgs import Calibration
from handover.perception.calibration import solve_sensor_to_sensor
from handover.perception.calibration.residual import (
    build_residual_model,
    build_sensor_fit_uncertainty,
)
from handover.perception.fusion import FusionEngine, FusionParams
from handover.perception.refine import RefineParams
from handover.sim.calibration import build_sim_calibration
from handover.sim.scenario import Range, Scenario, SensorMoveSpec, load_scenario
from handover.sim.sessions import simulate_tracking_session
from handover.sim.world import World
from handover.spatial import Pose
from handover.tools.calibrate import _track


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=4.0, help="session length per seed")
    ap.add_argument("--seeds", default="1", help="comma-separated session seeds")
    ap.add_argument("--first", type=float, default=30.0, help="first knock (s)")
    ap.add_argument("--every", type=float, default=60.0, help="time between knocks (s)")
    ap.add_argument(
        "--grace", type=float, default=10.0, help="a flag this soon after a knock is its detection"
    )
    ap.add_argument("--no-knocks", action="store_true", help="undisturbed sessions only")
    ap.add_argument(
        "--measured-model",
        type=float,
        default=0.0,
        metavar="S",
        help="calibrate the bottom sensor on an S-second session, residual model included",
    )
    ap.add_argument(
        "--clock-drift-ppm",
        type=float,
        default=0.0,
        help="the bottom sensor's host clock runs fast by this much (ppm) the whole session",
    )
    ap.add_argument(
        "--scenario",
        default="default",
        help='scenario name or TOML file (e.g. one with sensor_model = "prior")',
    )
    ap.add_argument("--verbose", action="store_true", help="print every calibration event")
    args = ap.parse_args()
    total_quiet_s = 0.0
    delays: list[float] = []
    clears: list[float] = []
    false_alarms = 0
    for seed in (int(s) for s in args.seeds.split(",")):
        sc = load_scenario(args.scenario)
        dur = args.minutes * 60.0
        knocks = (
            []
            if args.no_knocks
            else [
                args.first + k * args.every
                for k in range(int((dur - args.first) // args.every) + 1)
                if args.first + k * args.every < dur - 5.0
            ]
        )
        sens = list(sc.sensors)
        ppm = Range(lo=args.clock_drift_ppm, hi=args.clock_drift_ppm)
        sens[1] = sens[1].model_copy(
            update={
                "clock_drift_ppm": ppm,
                "moves": tuple(
                    SensorMoveSpec(
                        at_s=t,
                        translation_m=(0.05, 0, 0),
                        rotation_deg=(0, 0, 3.0),
                        random_direction=True,
                    )
                    for t in knocks
                ),
            }
        )
        sc = sc.model_copy(update={"sensors": tuple(sens)})
        frames = simulate_tracking_session(sc, seed, dur)
        cal = build_sim_calibration(sc, World(sc, 1, seed).rng_calibration)
        if args.measured_model > 0:
            cal = measured_calibration(sc, cal, seed, args.measured_model)
        eng = FusionEngine(
            sc.sensor_ids, cal, FusionParams(method="weighted", refine=RefineParams(mode="apply"))
        )
        rows = sorted((f.host_time_ns, sid, f) for sid, fs in frames.items() for f in fs)
        for t, _, f in rows:
            eng.on_frame(f, t + 2_000_000)
        taken = eng.take_events()
        events = [(e.t_ns / 1e9, e.kind) for e in taken]
        if args.verbose:
            for e in taken:
                print(
                    f"seed {seed}: {e.t_ns / 1e9 - rows[0][0] / 1e9:7.1f} s {e.kind}: {e.message}"
                )
        t0 = rows[0][0] / 1e9  # host clock ≈ session time (offsets are ms)
        quiet_from: float = 0.0
        for i, kt in enumerate(knocks):
            flags = [t - t0 for t, k in events if k == "flagged" and kt <= t - t0 < kt + args.grace]
            cl = [t - t0 for t, k in events if k == "cleared" and t - t0 >= kt]
            d = flags[0] - kt if flags else None
            c = cl[0] - kt if cl else None
            print(
                f"seed {seed} knock {i + 1} at {kt:.0f} s: flagged after "
                f"{'never' if d is None else f'{d:.2f} s'}, cleared after "
                f"{'never' if c is None else f'{c:.1f} s'}"
            )
            if d is not None:
                delays.append(d)
            if c is not None:
                clears.append(c)
            total_quiet_s += max(kt - quiet_from, 0.0)
            quiet_from = (kt + c + 2.0) if c is not None else dur
        total_quiet_s += max(dur - quiet_from, 0.0)
        for te, k in events:
            ts = te - t0
            if k == "flagged" and not any(kt <= ts < kt + args.grace for kt in knocks):
                false_alarms += 1
                print(f"seed {seed}: FALSE ALARM at {ts:.1f} s")
        print(f"seed {seed}: events {[(round(t - t0, 2), k) for t, k in events]}")
    print(
        f"knocks {len(delays)} detected: delay median {sorted(delays)[len(delays) // 2] if delays else float('nan'):.2f} s, "
        f"max {max(delays) if delays else float('nan'):.2f} s; cleared (refined) after median "
        f"{sorted(clears)[len(clears) // 2] if clears else float('nan'):.1f} s; "
        f"false alarms {false_alarms} in {total_quiet_s / 3600:.3f} h undisturbed"
    )


def measured_calibration(sc: Scenario, cal: Calibration, seed: int, seconds: float) -> Calibration:
    """``cal`` with the bottom sensor as ``handover calibrate sensors`` fits it on an undisturbed
    session of ``seconds`` (seed ``seed + 10_000``), with the residual model and the promise."""
    quiet = sc.model_copy(
        update={"sensors": tuple(s.model_copy(update={"moves": ()}) for s in sc.sensors)}
    )
    frames = simulate_tracking_session(quiet, seed + 10_000, seconds)
    ref, other = (_track(frames[s], use_host_time=True) for s in ("top", "bottom"))
    fit = solve_sensor_to_sensor(ref, other, max_time_offset_ns=30_000_000)
    residual = build_residual_model(ref, other, fit)
    promise = build_sensor_fit_uncertainty(ref, other, fit, residual)
    top = cal.for_sensor("top")
    w, x, y, z = top.orientation_in_robot_wxyz
    robot_T_top = Pose.from_scipy(top.position_in_robot_m, Rotation.from_quat([x, y, z, w]))
    robot_T_bottom = robot_T_top.compose(fit.transform)
    bottom = cal.for_sensor("bottom").model_copy(
        update={
            "position_in_robot_m": robot_T_bottom.translation_m,
            "orientation_in_robot_wxyz": robot_T_bottom.wxyz,
            "time_offset_ns": int(fit.time_offset_ns) + int(top.time_offset_ns),
            "residual": residual,
            "uncertainty": promise,
        }
    )
    print(
        f"measured model on {seconds:g} s: sigma {residual.sigma_m * 1e3:.1f} mm, rho "
        f"{residual.joint_correlation:.2f}, tau {residual.correlation_time_s:.2f} s, bias "
        f"{residual.bias_sigma_m * 1e3:.1f} mm; promise "
        f"{np.degrees(promise.rotation_sigma_rad):.2f} deg / {promise.translation_sigma_m * 1e3:.1f} mm"
    )
    return cal.model_copy(
        update={"sensors": tuple(bottom if c.sensor_id == "bottom" else c for c in cal.sensors)}
    )


if __name__ == "__main__":
    main()
