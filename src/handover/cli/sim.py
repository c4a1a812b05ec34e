"""``up``, ``sim``: the simulated handover and simulated recording sessions."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from handover.cli.common import (
    Add,
    UsageError,
    add_log_level,
    output_file,
    setup_logging,
    stop_event,
)

__all__ = ["register"]

METHODS_HELP = "fusion method: top, bottom, average, weighted (paper), kalman (ours)"


def cmd_up(args: argparse.Namespace) -> int:
    from handover.config import ConfigError
    from handover.perception.fusion import check_method
    from handover.sim.scenario import load_scenario
    from handover.tools.launcher import UpOptions, print_result, run_up

    try:
        sc = load_scenario(args.scenario)
        check_method(args.method, sc.sensor_ids)
    except (ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    setup_logging(args.log_level)
    logging.getLogger("handover").info(
        "starting router, world, kinect_top, kinect_bottom, fusion, planner, arm_ctrl%s",
        ", recorder" if args.record else "",
    )
    stop = stop_event()
    opts = UpOptions(
        experiment=args.experiment,
        method=args.method,
        seed=args.seed,
        scenario=args.scenario,
        record=Path(args.record) if args.record else None,
        port=args.port,
        timeout_s=args.timeout,
        log_dir=Path(args.log_dir) if args.log_dir else None,
    )

    def announce(ep: str) -> None:
        # flushed at once: a script or a person reads it while the handover runs
        print(
            f"router: {ep}  (attach: handover monitor -e {ep}; "
            f"handover viz -e {ep}; handover record -e {ep} -o run.mcap)",
            flush=True,
        )

    try:
        result = run_up(opts, stop, on_router=announce)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return print_result(result, opts)


def cmd_sim(args: argparse.Namespace) -> int:
    from handover.tools import calibrate as cal

    if args.seconds <= 0 or args.points < 3 or args.noise < 0:
        raise UsageError("need --seconds > 0, --points ≥ 3, --noise ≥ 0")
    out = output_file(args.output)
    try:
        if args.what == "session":
            from handover.sim.scenario import load_scenario
            from handover.sim.sessions import simulate_tracking_session

            frames = simulate_tracking_session(
                load_scenario(args.scenario), args.seed, args.seconds
            )
            n = cal.write_session_log(frames, out)
            print(
                f"wrote {n} body frames ({args.seconds:g} s, sensors {', '.join(frames)}) "
                f"to {args.output}"
            )
        else:
            text = cal.simulate_hand_eye_points(
                args.scenario, args.sensor, args.points, args.seed, args.noise
            )
            out.write_text(text)
            print(f"wrote {args.points} hand-eye points of sensor {args.sensor} to {args.output}")
    except (ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def cmd_fit_sensor(args: argparse.Namespace) -> int:
    from handover.tools.fit_sensor import fit_sensor_command

    try:
        report = fit_sensor_command(
            [Path(f) for f in args.files],
            [(Path(a), Path(b)) for a, b in args.pair or []],
            output_file(args.output, "sensor model"),
            frame_synchronous=args.frame_synchronous,
            stats_out=output_file(args.stats, "statistics file") if args.stats else None,
            figure=output_file(args.figure, "figure") if args.figure else None,
            scenario=args.scenario,
            seconds=args.seconds,
            notes=args.provenance or [],
        )
    except (ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    print("\n".join(report))
    return 0


def register(add: Add) -> None:
    sp = add(
        "up",
        cmd_up,
        "run one simulated handover with every service as its own process "
        "(router, world, kinect_top, kinect_bottom, fusion, planner, arm_ctrl, recorder)",
        zenoh=False,
    )
    sp.add_argument(
        "--experiment",
        type=int,
        choices=(1, 2, 3, 4),
        default=1,
        help="1 palms down, 2 palms up, 3/4 the same with a mid-way move (default 1)",
    )
    sp.add_argument("--method", default="weighted", help=METHODS_HELP + " (default weighted)")
    sp.add_argument("--seed", type=int, default=0, help="repetition seed (receiver, noise, timing)")
    sp.add_argument("--scenario", default="default", help="scenario name or TOML file")
    sp.add_argument("--record", metavar="FILE.mcap", help="record every key into this MCAP file")
    sp.add_argument(
        "--port",
        type=int,
        help="router port on 127.0.0.1 (default: a free one); the endpoint is printed at "
        "start (router: tcp/127.0.0.1:PORT): attach a monitor, viz or recorder with -e it",
    )
    sp.add_argument(
        "--timeout", type=float, default=120.0, help="give up after this many seconds (120)"
    )
    sp.add_argument("--log-dir", help="where the services' logs go (default: a temporary folder)")
    add_log_level(sp)

    top = add(
        "sim",
        cmd_sim,
        "simulated recording sessions (session, hand-eye-points) and the sensor model's fit "
        "to real recordings (fit-sensor)",
        zenoh=False,
    )
    ssub = top.add_subparsers(dest="what", required=True, metavar="WHAT")
    for what, help_ in (
        ("session", "both sensors tracking a freely moving person (MCAP)"),
        ("hand-eye-points", "gripper positions seen by one sensor (CSV)"),
    ):
        sp = ssub.add_parser(what, help=help_, description=help_)
        sp.set_defaults(fn=cmd_sim)
        sp.add_argument(
            "-o", "--output", required=True, help="the .mcap (session) or .csv to write"
        )
        sp.add_argument("--scenario", default="default", help="scenario name or TOML file")
        sp.add_argument("--seed", type=int, default=0, help="random seed (0)")
        sp.add_argument(
            "--seconds", type=float, default=120.0, help="session: length in s (paper: 2 min)"
        )
        sp.add_argument("--sensor", default="top", help="hand-eye-points: observing sensor")
        sp.add_argument("--points", type=int, default=20, help="hand-eye-points: how many (20)")
        sp.add_argument(
            "--noise",
            type=float,
            default=0.005,
            help="hand-eye-points: std of locating the gripper in the point cloud, m (0.005)",
        )
    fit_help = (
        "fit the body-tracker model to real recordings (k4abt JSON / CSV): writes a sensor "
        "model file a scenario names with sensor_model = ..."
    )
    sp = ssub.add_parser("fit-sensor", help=fit_help, description=fit_help)
    sp.set_defaults(fn=cmd_fit_sensor)
    sp.add_argument(
        "files",
        nargs="*",
        metavar="RECORDING",
        help="recordings for the per-sensor statistics (.json offline_processor-style, .csv "
        "SDK joint export); jitter needs real timestamps at ≥ 20 Hz",
    )
    sp.add_argument(
        "--pair",
        nargs=2,
        action="append",
        metavar=("A", "B"),
        help="two recordings of one synchronised pair (repeatable): disagreement, bias",
    )
    sp.add_argument(
        "--frame-synchronous",
        action="store_true",
        help="pair frames by index (the recorder wrote one frame per capture of both), not "
        "by timestamp",
    )
    sp.add_argument("-o", "--output", required=True, help="the sensor model TOML to write")
    sp.add_argument("--stats", help="also write the measured distributions (quantile tables)")
    sp.add_argument(
        "--figure", help="also simulate with the fitted model and plot real vs simulated CDFs"
    )
    sp.add_argument("--scenario", default="default", help="scenario for --figure (default)")
    sp.add_argument(
        "--seconds", type=float, default=60.0, help="simulated session length for --figure (60)"
    )
    sp.add_argument(
        "--provenance",
        action="append",
        metavar="TEXT",
        help="a line of provenance for the file (repository, commit, licence...); repeatable",
    )
