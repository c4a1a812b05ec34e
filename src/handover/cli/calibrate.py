"""``calibrate``: sensor-to-sensor (Horn), hand-eye (Nelder-Mead), eq. 3's α."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from handover.cli.common import EXIT_FAIL, Add, UsageError, csv_strs, output_file

__all__ = ["register"]


def cmd_calibrate(args: argparse.Namespace) -> int:
    from handover.tools import calibrate as cal

    inputs = [Path(p) for p in args.input]
    ids = csv_strs(args.sensor_ids) if args.sensor_ids else None
    if args.what in ("accept", "rollback"):
        return _accept_or_rollback(args, inputs)
    out = output_file(args.output, "calibration file") if args.output else None
    try:
        if args.what == "sensors":
            c, report = cal.calibrate_sensors(
                inputs,
                args.reference,
                Path(args.into) if args.into else None,
                args.max_offset_ms,
                sensor_ids=ids,
                force=args.force,
            )
        elif args.what == "hand-eye":
            if len(inputs) != 1:
                raise ValueError("hand-eye takes one CSV of points")
            c, report = cal.calibrate_hand_eye(
                inputs[0], args.sensor, Path(args.into) if args.into else None
            )
        else:
            alpha, report = cal.calibrate_alpha(
                inputs, args.quantile, args.threshold, sensor_ids=ids
            )
            print("\n".join(report))
            print(f"set fusion.confidence.alpha_m_s3 = {alpha:.0f}")
            return 0
    except cal.CalibrationSuspect as exc:
        print("\n".join(exc.report))
        for w in exc.warnings:
            print(f"WARNING: {w}", file=sys.stderr)
        print(
            "handover calibrate sensors: the fit is suspect (see the warnings); nothing "
            "written. Fix the input, or pass --force to write it anyway",
            file=sys.stderr,
        )
        return EXIT_FAIL
    except (ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    print("\n".join(report))
    if not args.output:
        print("(no -o given: nothing written)")
        return 0
    assert out is not None
    try:
        cal.write_calibration(c, out)
    except OSError as exc:  # e.g. no permission: one line
        raise UsageError(f"cannot write {out}: {exc.strerror or exc}") from None
    print(f"wrote {args.output} ({c.calibration_id}: {', '.join(s.sensor_id for s in c.sensors)})")
    return 0


def _accept_or_rollback(args: argparse.Namespace, inputs: list[Path]) -> int:
    from handover.adapters.calibration.file import (
        accept_refined_calibration,
        rollback_calibration,
    )

    if len(inputs) != 1:
        raise UsageError(f"{args.what} takes one installed calibration file, got {len(inputs)}")
    installed = inputs[0]
    try:
        if args.what == "accept":
            old, new, backup = accept_refined_calibration(
                installed, Path(args.refined) if args.refined else None
            )
            print(
                f"installed {new.calibration_id} in {installed} (refines {old.calibration_id}, "
                f"kept as {backup}); `handover calibrate rollback {installed}` undoes this"
            )
        else:
            if args.refined:
                raise ValueError("rollback takes no --refined")
            new, old, backup = rollback_calibration(installed)
            print(
                f"restored {old.calibration_id} in {installed} from {backup} "
                f"(was {new.calibration_id})"
            )
    except (ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def register(add: Add) -> None:
    sp = add(
        "calibrate",
        cmd_calibrate,
        "calibrate: sensor-to-sensor (Horn), hand-eye (Nelder-Mead) or eq. 3's α from clean "
        "tracking",
        zenoh=False,
    )
    sp.add_argument(
        "what",
        choices=("sensors", "hand-eye", "alpha", "accept", "rollback"),
        help="sensors: the non-reference sensors to the reference (eq. 1); hand-eye: the robot "
        "to one sensor (eq. 2); alpha: eq. 3's jerk scale; accept: install the newest refined "
        "calibration the fusion wrote beside the installed file (INPUT; the replaced one is "
        "kept as <stem>.previous-<id>.json); rollback: put back what the last accept replaced",
    )
    sp.add_argument(
        "input",
        nargs="+",
        help="sensors/alpha: an MCAP log of body frames, or one recording per sensor "
        "(.json offline_processor-style, .csv SDK joint export; named by --sensor-ids); "
        "hand-eye: a CSV sensor_x,sensor_y,sensor_z,robot_x,robot_y,robot_z (m); "
        "accept/rollback: the installed calibration JSON (the fusion's calibration_file)",
    )
    sp.add_argument(
        "--refined",
        help="accept: this refined calibration file instead of the newest beside the installed "
        "one (it must refine the installed calibration)",
    )
    sp.add_argument(
        "--sensor-ids",
        help="recordings: the sensor id of each file in order (default top,bottom,...)",
    )
    sp.add_argument(
        "--force",
        action="store_true",
        help="sensors: write the calibration even when the fit is suspect (clock offset at "
        "its bound, more than a quarter of the pairs rejected)",
    )
    sp.add_argument("-o", "--output", help="calibration JSON to write")
    sp.add_argument("--into", help="an existing calibration to compose with (eq. 2)")
    sp.add_argument("--reference", default="top", help="sensors: reference sensor (paper: S1, top)")
    sp.add_argument("--sensor", default="top", help="hand-eye: the sensor the points were seen by")
    sp.add_argument(
        "--max-offset-ms",
        type=float,
        default=100.0,
        help="sensors: search the clock offset within ± this (0: assume synchronised)",
    )
    sp.add_argument(
        "--quantile", type=float, default=0.99, help="alpha: clean-frame quantile (0.99)"
    )
    sp.add_argument(
        "--threshold", type=float, default=0.5, help="alpha: tracking threshold on w (0.5)"
    )
