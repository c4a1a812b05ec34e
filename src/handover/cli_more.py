"""Commands of the simulation, calibration and benchmarks (kept apart to keep cli.py small)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

__all__ = ["register"]

Add = Callable[..., argparse.ArgumentParser]
EXIT_USAGE = 2


def _csv_ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


def _csv(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


# -- handover up ---------------------------------------------------------------------------------
def cmd_up(args: argparse.Namespace) -> int:
    import logging

    from handover.cli import _setup_logging, _stop_event
    from handover.tools.launcher import UpOptions, print_result, run_up

    _setup_logging(args.log_level)
    logging.getLogger("handover").info(
        "starting router, world, kinect_top, kinect_bottom, fusion, planner, arm_ctrl%s",
        ", recorder" if args.record else "",
    )
    stop = _stop_event()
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
    result = run_up(opts, stop)
    return print_result(result, opts)


# -- benchmarks ----------------------------------------------------------------------------------
def cmd_bench(args: argparse.Namespace) -> int:
    name = args.which
    r: object
    if name == "codec":
        from handover.bench import codec_bench

        r = codec_bench.main(args.seconds)
    elif name == "hop":
        from handover.bench import hop_bench

        r = hop_bench.main(args.rate or 30.0, args.n or 600)
    elif name == "recorder":
        from handover.bench import recorder_bench

        r = recorder_bench.main(args.n or 100_000, args.rate or 25_000.0)
    elif name == "pipeline":
        from handover.bench import pipeline_bench

        r = pipeline_bench.main(args.seconds if args.seconds != 2.0 else 10.0)
    elif name == "fusion":
        from handover.bench import fusion_bench

        r = fusion_bench.main(args.seeds)
    elif name == "controller":
        from handover.robot import bench as robot_bench

        robot_bench.main()
        r = None
    elif name == "table1":
        return cmd_table1(args)
    else:  # argparse restricts the choices
        raise AssertionError(name)
    if args.json and r is not None:
        print(json.dumps(r))
    return 0


def cmd_table1(args: argparse.Namespace) -> int:
    from handover.config import ConfigError
    from handover.sim.table1 import format_table1, progress_bar, run_table1, write_outputs

    try:
        t = run_table1(
            args.scenario,
            methods=args.methods,
            experiments=args.experiments,
            reps=args.reps,
            seed=args.seed,
            jobs=args.jobs,
            progress=None if args.quiet else progress_bar,
        )
    except (ConfigError, ValueError) as exc:
        print(f"handover bench table1: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(format_table1(t))
    out = Path(args.out)
    written = write_outputs(t, out)
    if not args.no_plots:
        from handover.sim.plots import write_plots

        written += write_plots(t, out, seed=args.seed)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


# -- calibration ---------------------------------------------------------------------------------
def cmd_calibrate(args: argparse.Namespace) -> int:
    from handover.tools import calibrate as cal

    try:
        if args.what == "sensors":
            c, report = cal.calibrate_sensors(
                Path(args.input),
                args.reference,
                Path(args.into) if args.into else None,
                args.max_offset_ms,
            )
        elif args.what == "hand-eye":
            c, report = cal.calibrate_hand_eye(
                Path(args.input), args.sensor, Path(args.into) if args.into else None
            )
        else:
            alpha, report = cal.calibrate_alpha(Path(args.input), args.quantile, args.threshold)
            print("\n".join(report))
            print(f"set fusion.confidence.alpha_m_s3 = {alpha:.0f}")
            return 0
    except (ValueError, OSError) as exc:
        print(f"handover calibrate {args.what}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print("\n".join(report))
    if not args.output:
        print("(no -o given: nothing written)")
        return 0
    cal.write_calibration(c, Path(args.output))
    print(f"wrote {args.output} ({c.calibration_id}: {', '.join(s.sensor_id for s in c.sensors)})")
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from handover.tools import calibrate as cal

    if args.seconds <= 0 or args.points < 3 or args.noise < 0:
        print("handover sim: need --seconds > 0, --points ≥ 3, --noise ≥ 0", file=sys.stderr)
        return EXIT_USAGE
    try:
        if args.what == "session":
            from handover.sim.scenario import load_scenario
            from handover.sim.sessions import simulate_tracking_session

            frames = simulate_tracking_session(
                load_scenario(args.scenario), args.seed, args.seconds
            )
            n = cal.write_session_log(frames, Path(args.output))
            print(
                f"wrote {n} body frames ({args.seconds:g} s, sensors {', '.join(frames)}) "
                f"to {args.output}"
            )
        else:
            text = cal.simulate_hand_eye_points(
                args.scenario, args.sensor, args.points, args.seed, args.noise
            )
            Path(args.output).write_text(text)
            print(f"wrote {args.points} hand-eye points of sensor {args.sensor} to {args.output}")
    except (ValueError, OSError) as exc:
        print(f"handover sim {args.what}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return 0


def register(add: Add) -> None:
    sp = add(
        "calibrate",
        cmd_calibrate,
        "calibrate: sensor-to-sensor (Horn), hand-eye "
        "(Nelder-Mead) or eq. 3's α from clean tracking",
        zenoh=False,
    )
    sp.add_argument("what", choices=("sensors", "hand-eye", "alpha"))
    sp.add_argument(
        "input",
        help="sensors/alpha: an MCAP log of body frames; hand-eye: a CSV "
        "sensor_x,sensor_y,sensor_z,robot_x,robot_y,robot_z (m)",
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
    sp.add_argument("--quantile", type=float, default=0.99, help="alpha: clean-frame quantile")
    sp.add_argument("--threshold", type=float, default=0.5, help="alpha: tracking threshold on w")

    sp = add("sim", cmd_sim, "simulated recording sessions for calibration", zenoh=False)
    sp.add_argument(
        "what",
        choices=("session", "hand-eye-points"),
        help="session: both sensors tracking a freely moving person (MCAP); "
        "hand-eye-points: gripper positions seen by one sensor (CSV)",
    )
    sp.add_argument("-o", "--output", required=True, help="the .mcap (session) or .csv to write")
    sp.add_argument("--scenario", default="default", help="scenario name or TOML file (default)")
    sp.add_argument("--seed", type=int, default=0, help="random seed (0)")
    sp.add_argument(
        "--seconds", type=float, default=120.0, help="session: length in s (paper: two minutes)"
    )
    sp.add_argument("--sensor", default="top", help="hand-eye-points: the observing sensor (top)")
    sp.add_argument("--points", type=int, default=20, help="hand-eye-points: how many (20)")
    sp.add_argument(
        "--noise",
        type=float,
        default=0.005,
        help="hand-eye-points: std of locating the gripper in the point cloud, m (0.005)",
    )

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
    sp.add_argument(
        "--method",
        default="weighted",
        help="fusion method: top, bottom, average, weighted (paper), kalman (ours)",
    )
    sp.add_argument("--seed", type=int, default=0, help="repetition seed (receiver, noise, timing)")
    sp.add_argument("--scenario", default="default", help="scenario name or TOML file")
    sp.add_argument("--record", metavar="FILE.mcap", help="record every key into this MCAP file")
    sp.add_argument("--port", type=int, help="router port (default: a free one)")
    sp.add_argument("--timeout", type=float, default=120.0, help="give up after this many seconds")
    sp.add_argument("--log-dir", help="where the services' logs go (default: a temporary folder)")
    sp.add_argument("--log-level", default="INFO")

    sp = add("bench", cmd_bench, "run a benchmark and print its figures", zenoh=False)
    sp.add_argument(
        "which",
        choices=("codec", "hop", "pipeline", "recorder", "fusion", "controller", "table1"),
        help="codec: body-frame codec vs JSON; hop: zenoh latency between processes; "
        "pipeline: sensor → fused hands → arm target across processes; "
        "recorder: MCAP recorder throughput; fusion: every method on a scripted "
        "occlusion vs an oracle; controller: 1 kHz step cost and the "
        "paper's Fig. 9; table1: the paper's Table I from the simulation",
    )
    sp.add_argument("--seconds", type=float, default=2.0, help="codec: measuring time")
    sp.add_argument(
        "--rate", type=float, default=None, help="hop: Hz (30); recorder: msg/s offered (25000)"
    )
    sp.add_argument("-n", type=int, default=None, help="samples (hop 600, recorder 100000)")
    sp.add_argument("--json", action="store_true", help="also print the figures as JSON")
    sp.add_argument("--seeds", type=int, default=5, help="fusion: scripted occlusions to run")
    g = sp.add_argument_group("table1")
    g.add_argument("--reps", type=int, default=30, help="repetitions per method × experiment (30)")
    g.add_argument(
        "--methods",
        type=_csv,
        default=["top", "bottom", "average", "weighted", "kalman"],
        help="comma-separated (default top,bottom,average,weighted,kalman)",
    )
    g.add_argument(
        "--experiments", type=_csv_ints, default=[1, 2, 3, 4], help="comma-separated (1,2,3,4)"
    )
    g.add_argument("--scenario", default="default", help="scenario name or TOML file")
    g.add_argument("--jobs", type=int, default=None, help="worker processes (default: CPU count)")
    g.add_argument("--seed", type=int, default=0, help="base seed of the repetitions")
    g.add_argument("--out", default="out/table1", help="output folder (table1.json, PNG plots)")
    g.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
