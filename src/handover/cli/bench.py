"""``bench``: benchmarks that print figures, and the paper's Table I."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from handover.bench.zenoh_modes import ZENOH_MODES
from handover.cli.common import Add, UsageError, csv_ints, csv_strs

__all__ = ["register"]

BENCHES = (
    "codec",
    "hop",
    "pipeline",
    "recorder",
    "fusion",
    "controller",
    "loop-gaps",
    "table1",
    "sweep",
)


#: The benches that take each measuring option (the rest would ignore it: refused instead).
TAKES = {
    "--seconds": ("codec", "pipeline", "recorder", "loop-gaps"),
    "--rate": ("hop", "recorder", "loop-gaps"),
    "-n": ("hop",),
    "--zenoh-mode": ("hop", "pipeline"),
    "--realtime": ("pipeline",),
}


def _seconds(args: argparse.Namespace, default: float) -> float:
    return float(args.seconds) if args.seconds is not None else default


def cmd_bench(args: argparse.Namespace) -> int:
    name = args.which
    if name != "sweep" and args.file is not None:
        raise UsageError(f"bench {name} takes no file argument (got {args.file!r})")
    for flag, benches in TAKES.items():
        given = getattr(args, flag.lstrip("-").replace("-", "_"))
        if given is not None and given is not False and name not in benches:
            raise UsageError(f"bench {name} takes no {flag}; it is for: {', '.join(benches)}")
    if args.seconds is not None and not args.seconds > 0:
        raise UsageError(f"--seconds must be > 0 (got {args.seconds})")
    r: object
    if name == "codec":
        from handover.bench import codec_bench

        r = codec_bench.main(_seconds(args, 2.0))
    elif name == "hop":
        from handover.bench import hop_bench

        r = hop_bench.main(args.rate or 30.0, args.n or 600, args.zenoh_mode or "client")
    elif name == "recorder":
        from handover.bench import recorder_bench

        r = recorder_bench.main(_seconds(args, 4.0), args.rate or 10_000.0, args.queue_mb)
    elif name == "pipeline":
        from handover.bench import pipeline_bench
        from handover.transport.realtime import RealtimeError

        try:
            r = pipeline_bench.main(
                _seconds(args, 10.0), args.zenoh_mode or "client", realtime=args.realtime
            )
        except RealtimeError as exc:
            raise UsageError(f"bench pipeline --realtime: {exc}") from None
    elif name == "fusion":
        from handover.bench import fusion_bench

        r = fusion_bench.main(args.seeds)
    elif name == "controller":
        from handover.bench import controller_bench

        r = controller_bench.main()
    elif name == "loop-gaps":
        from handover.bench import loop_gaps_bench

        r = loop_gaps_bench.main(_seconds(args, 20.0), args.rate or 1000.0)
    elif name == "sweep":
        return cmd_sweep(args)
    else:
        return cmd_table1(args)
    if args.json and r is not None:
        print(json.dumps(r))
    return 0


def _interrupted(results: Path) -> int:
    from handover.bench.sweep import read_results

    n = len(read_results(results))
    print(
        f"\ninterrupted: {n} finished run(s) are kept in {results}; run the same command again "
        "to resume (finished runs are not run again)",
        file=sys.stderr,
    )
    return 130


def cmd_sweep(args: argparse.Namespace) -> int:
    from handover.bench.sweep import (
        format_sweep_summary,
        load_sweep,
        progress_bar,
        run_sweep,
        write_sweep_tables,
    )
    from handover.config import ConfigError

    if args.file is None:
        raise UsageError("bench sweep needs a sweep file: handover bench sweep SWEEP.toml")
    try:
        sweep = load_sweep(args.file)
    except ConfigError as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    out = Path(args.out) if args.out is not None else Path("out") / "sweeps" / sweep.name
    results = out / "runs.jsonl"
    try:
        res = run_sweep(
            sweep,
            results=results,
            jobs=args.jobs,
            cluster=args.cluster,
            fresh=args.fresh,
            progress=None if args.quiet else progress_bar,
        )
    except KeyboardInterrupt:
        return _interrupted(results)
    except ConfigError as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    print(format_sweep_summary(res))
    written = write_sweep_tables(res, out)
    if not args.no_plots:
        from handover.bench.sweep_plots import write_sweep_plots

        written += write_sweep_plots(res, out)
    print("wrote " + ", ".join(str(p) for p in [results, *written]))
    return 0


def cmd_table1(args: argparse.Namespace) -> int:
    from handover.bench.lockstep import SimSettings
    from handover.bench.table1 import format_table1, progress_bar, run_table1, write_outputs
    from handover.config import ConfigError

    out = Path(args.out) if args.out is not None else Path("out") / "table1"
    results = out / "runs.jsonl"
    try:
        t = run_table1(
            args.scenario,
            settings=SimSettings(arm_step=args.arm_step),
            methods=args.methods,
            experiments=args.experiments,
            reps=args.reps,
            seed=args.seed,
            jobs=args.jobs,
            progress=None if args.quiet else progress_bar,
            results=results,
            cluster=args.cluster,
            fresh=args.fresh,
        )
    except KeyboardInterrupt:
        return _interrupted(results)
    except (ConfigError, ValueError) as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    print(format_table1(t))
    written = write_outputs(t, out)
    if not args.no_plots:
        from handover.bench.plots import write_plots

        written += write_plots(t, out, seed=args.seed)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def register(add: Add) -> None:
    sp = add("bench", cmd_bench, "run a benchmark and print its figures", zenoh=False)
    sp.add_argument(
        "which",
        choices=BENCHES,
        help="codec: body-frame codec vs JSON; hop: zenoh latency between processes; "
        "pipeline: sensor → fused hands → arm target across processes; "
        "recorder: MCAP recorder throughput; fusion: every method on a scripted "
        "occlusion vs an oracle; controller: 1 kHz step cost and the "
        "paper's Fig. 9; loop-gaps: time between the arm loop's torque commands (what "
        "baxter.command_timeout_s must exceed); table1: the paper's Table I from the simulation "
        "(one sweep); sweep: the sweep file FILE (docs/sweeps.md)",
    )
    sp.add_argument(
        "file",
        nargs="?",
        default=None,
        help="sweep: the sweep file (TOML), e.g. docs/sweeps/*.toml",
    )
    sp.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="measuring time: codec (2), pipeline (10), loop-gaps (20 per loop); recorder: "
        "flood length (4); the other benches take none",
    )
    sp.add_argument(
        "--rate",
        type=float,
        default=None,
        help="hop: Hz (30); recorder: the 1× rate offered, msg/s (10000; 2× is twice it); "
        "loop-gaps: loop Hz (1000)",
    )
    sp.add_argument("-n", type=int, default=None, help="samples (hop 600)")
    sp.add_argument(
        "--zenoh-mode",
        choices=ZENOH_MODES,
        default=None,
        help="hop, pipeline: how the processes join zenoh: client (through the router, the "
        "default deployment) or peer (each also listens on loopback and links to the others "
        "directly: one transit a hop instead of two)",
    )
    sp.add_argument(
        "--realtime",
        action="store_true",
        help="pipeline: run the router, sensors, fusion, planner and arm controller under "
        "SCHED_FIFO at a real cell's priorities (services/*/real.toml; needs root or "
        "RLIMIT_RTPRIO ≥ 40)",
    )
    sp.add_argument(
        "--queue-mb",
        type=float,
        default=16.0,
        help="recorder: the recorder's queue bound, MiB (16: small enough to fill in seconds)",
    )
    sp.add_argument("--json", action="store_true", help="also print the figures as JSON")
    sp.add_argument("--seeds", type=int, default=5, help="fusion: scripted occlusions to run (5)")
    g = sp.add_argument_group("table1")
    g.add_argument("--reps", type=int, default=30, help="repetitions per method × experiment (30)")
    g.add_argument(
        "--methods",
        type=csv_strs,
        default=["top", "bottom", "average", "weighted", "kalman"],
        help="comma-separated (default top,bottom,average,weighted,kalman)",
    )
    g.add_argument(
        "--experiments", type=csv_ints, default=[1, 2, 3, 4], help="comma-separated (1,2,3,4)"
    )
    g.add_argument("--scenario", default="default", help="scenario name or TOML file")
    g.add_argument("--seed", type=int, default=0, help="base seed of the repetitions (0)")
    g.add_argument(
        "--arm-step",
        choices=("auto", "compiled", "python"),
        default="auto",
        help="the simulation's 1 kHz arm step: compiled (C++), python (the reference), auto "
        "(compiled when the extension is importable, default); the results are the same",
    )
    r = sp.add_argument_group("table1 and sweep")
    r.add_argument(
        "--jobs", type=int, default=None, help="local worker processes (default: CPU count, ≤ 8)"
    )
    r.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS",
        help="run on the Dask scheduler at ADDRESS (tcp://HOST:8786) instead of local processes "
        "(pip install 'handover[cluster]'; deploy/README.md)",
    )
    r.add_argument(
        "--out",
        default=None,
        help="output folder (table1: out/table1; sweep: out/sweeps/NAME); finished runs are "
        "kept in OUT/runs.jsonl and not run again",
    )
    r.add_argument(
        "--fresh", action="store_true", help="run everything again, ignoring OUT/runs.jsonl"
    )
    r.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
