"""``record``, ``replay``, ``export``: MCAP logs."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
from pathlib import Path

from handover.cli.common import (
    Add,
    UsageError,
    add_log_level,
    open_tool_bus,
    output_file,
    setup_logging,
    stop_event,
    zenoh_settings,
)

__all__ = ["register"]

log = logging.getLogger("handover")


def _mcap_input(path_text: str) -> Path:
    """An existing MCAP file, or a one-line error saying what it is instead."""
    from handover.logs.mcap_io import check_mcap_file

    path = Path(path_text)
    try:
        check_mcap_file(path)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return path


def cmd_record(args: argparse.Namespace) -> int:
    from handover.logs.recorder import Recorder
    from handover.transport.runtime import HealthReporter, SystemdNotifier

    setup_logging(args.log_level)
    stop = stop_event()
    out = output_file(args.output, "recording")
    if out.exists() and not args.force:
        raise UsageError(f"{out} exists (use --force to overwrite)")
    if not args.max_queue_mb >= 0.0625:
        raise UsageError(
            f"--max-queue-mb must be at least 0.0625 (64 KiB), got {args.max_queue_mb}"
        )
    with open_tool_bus(args, "recorder", stop, wait_s=args.wait) as bus:
        bus.declare_alive("recorder")
        rec = Recorder(
            bus,
            out,
            args.keyexpr,
            flush_interval_s=args.flush_interval,
            max_queue_bytes=int(args.max_queue_mb * (1 << 20)),
            health=HealthReporter(bus, "recorder"),
        )
        log.info("recording %s into %s", args.keyexpr, out)
        notifier = SystemdNotifier()
        notifier.ready(f"recording {args.keyexpr} into {out}")
        if args.duration:
            threading.Timer(args.duration, stop.set).start()
        try:
            stats = rec.run(stop, on_tick=notifier.watchdog)
        finally:
            notifier.stopping()
    print(
        json.dumps(
            {
                "file": str(out),
                "received": stats.received,
                "written": stats.written,
                "bytes_written": stats.bytes_written,
                "dropped": stats.dropped,
                "peak_queue_bytes": stats.peak_queue_bytes,
            }
        )
    )
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from handover.logs.replay import replay
    from handover.transport.bus import open_session
    from handover.transport.links import BLOCK_WAIT_BEFORE_CLOSE
    from handover.transport.zenoh_config import SHM_OPTIMIZATION

    setup_logging(args.log_level)
    path = _mcap_input(args.file)
    if args.wait <= 0 or args.wait_subscriber < 0 or args.linger < 0 or args.stall_s <= 0:
        raise UsageError("need --wait > 0, --wait-subscriber ≥ 0, --linger ≥ 0 and --stall-s > 0")
    stop = stop_event()
    zs = zenoh_settings(args)
    # No implicit shared memory for large payloads (zenoh's default from 3 kB on loopback):
    # those bytes live in this process's pool, and a replay that exits while subscribers
    # still have them queued would take them along.
    # --fast is meant to be held back by a slow subscriber: zenoh's 5 s before it closes a
    # blocked link would lose what was queued on it (a --cfg given for the key still wins).
    stall = {BLOCK_WAIT_BEFORE_CLOSE: str(round(args.stall_s * 1e6))} if args.fast else {}
    zs = zs.merged(extra={**stall, **zs.extra, SHM_OPTIMIZATION: "false"})
    with open_tool_bus(
        args, "replay", stop, wait_s=args.wait, settings=zs, router_fallback=True
    ) as bus:
        is_router = bus.settings.mode == "router"
        # A second client session on the same router, to confirm the end (see logs.replay).
        confirm = open_session(bus.settings, stop) if bus.settings.mode == "client" else None
        try:
            stats = replay(
                bus.session,
                path,
                rate=None if args.fast else args.rate,
                keys=args.keys,
                loop=args.loop,
                stop=stop,
                wait_subscriber_s=args.wait_subscriber,
                confirm_with=confirm,
                is_router=is_router,
                linger_s=args.linger,
            )
        finally:
            if confirm is not None:
                confirm.close()
    print(
        json.dumps(
            {
                "published": stats.published,
                "skipped": stats.skipped,
                "loops": stats.loops,
                "truncated": stats.truncated,
                "router": "self" if is_router else "external",
                "confirmed": stats.confirmed,
                "subscriber_seen": stats.subscriber_seen,
                "max_late_ms": round(stats.max_late_s * 1e3, 3),
                "links_lost": stats.links_lost,
            }
        )
    )
    # A client's lost link took queued messages with it; a subscriber that left a router
    # replay early is said (logged) but may have meant to.
    return 1 if stats.links_lost and not is_router else 0


def cmd_export(args: argparse.Namespace) -> int:
    if args.foxglove:
        return _export_foxglove(args)
    from handover.logs.export import export_json

    path = _mcap_input(args.file)
    out = output_file(args.output)
    stats = export_json(path, out)
    print(
        json.dumps(
            {"written": stats.written, "skipped": stats.skipped, "truncated_input": stats.truncated}
        )
    )
    return _truncation_verdict(path, out, stats.written, stats.truncated)


def _truncation_verdict(path: Path, out: Path, written: int, truncated: bool) -> int:
    """A torn log (a recorder killed mid-write) exports what it holds, and says so; one that
    ends before its first message is an error, not an empty success."""
    if truncated and written == 0:
        out.unlink(missing_ok=True)
        raise UsageError(f"{path} ends before its first message (truncated): nothing exported")
    if truncated:
        print(
            f"handover export: {path} is truncated; exported the {written} messages before the cut",
            file=sys.stderr,
        )
    return 0


def _export_foxglove(args: argparse.Namespace) -> int:
    from handover.cli.look import load_view_calibration, make_scene_builder, view_settings
    from handover.viz.export import export_foxglove

    path = _mcap_input(args.file)
    out = output_file(args.output)
    calibration = load_view_calibration(args.calibration)
    builder = make_scene_builder(view_settings(args), calibration)()
    try:
        stats = export_foxglove(path, out, builder)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(
        json.dumps(
            {
                "read": stats.read,
                "written": stats.written,
                "skipped": stats.skipped,
                "left_out": stats.left_out,
                "truncated_input": stats.truncated,
            }
        )
    )
    return _truncation_verdict(path, out, stats.read, stats.truncated)


def cmd_rerun(args: argparse.Namespace) -> int:
    from handover.logs.diff import format_diff

    golden = Path(args.golden_dir)
    modes = [m for m in ("update_golden", "check_golden", "make_golden") if getattr(args, m)]
    if modes:
        from handover.tools import golden as gold

        if args.file is not None or args.output is not None or args.method or args.settings:
            raise UsageError(
                "--update-golden, --check-golden and --make-golden take no LOG, -o, --method "
                "or --settings (the golden logs use GOLDEN_DIR/settings.toml)"
            )
        if not (golden / "settings.toml").is_file():
            raise UsageError(f"no {golden / 'settings.toml'}: is --golden-dir the golden logs?")
        if args.make_golden:
            for p in gold.make_golden_inputs(golden):
                print(f"wrote {p} ({p.stat().st_size / 1e6:.2f} MB)")
        if args.make_golden or args.update_golden:
            for name, d in gold.update_golden(golden).items():
                print(f"== {name}: " + ("new" if d is None else "changes from the old expected"))
                if d is not None:
                    print(format_diff(d), end="")
            print("review the diffs above, then commit the golden logs")
            return 0
        import tempfile

        with tempfile.TemporaryDirectory() as work:
            diffs = gold.check_golden(golden, Path(work))
        for name, d in diffs.items():
            print(f"== {name}")
            print(format_diff(d), end="")
        bad = [n for n, d in diffs.items() if not d.passed]
        if bad:
            print(
                f"golden logs differ: {', '.join(bad)} "
                "(if intended: handover rerun --update-golden, then review and commit)"
            )
            return 1
        return 0

    from handover.logs.rerun import load_rerun_settings, rerun_log

    if args.file is None or args.output is None:
        raise UsageError("give LOG and -o OUT.mcap (or one of the --*-golden modes)")
    src = _mcap_input(args.file)
    out = output_file(args.output)
    if out.resolve() == src.resolve():
        raise UsageError("the output would overwrite the input log: give another -o")
    try:
        settings = load_rerun_settings(Path(args.settings) if args.settings else None, args.method)
        stats = rerun_log(src, out, settings)
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    print(
        json.dumps(
            {
                "file": str(out),
                "method": settings.fusion.method,
                "frames": stats.frames,
                "arm_states": stats.arm_states,
                "base_states": stats.base_states,
                "log_s": round((stats.last_ns - stats.first_ns) / 1e9, 3),
                "written": stats.written,
                "final_state": stats.final_state,
                "fusion_counters": stats.counters,
            }
        )
    )
    return 0


def cmd_diff(args: argparse.Namespace) -> int:
    from handover.logs.diff import diff_logs, format_diff, parse_tolerances

    a, b = _mcap_input(args.a), _mcap_input(args.b)
    try:
        tol, named = parse_tolerances(args.tol or [])
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.time_tol_ms < 0:
        raise UsageError(f"--time-tol-ms must be >= 0, got {args.time_tol_ms}")
    d = diff_logs(a, b, args.keys, tol, named, round(args.time_tol_ms * 1e6))
    print(format_diff(d, verbose=args.verbose), end="")
    return 0 if d.passed else 1


def register(add: Add) -> None:
    sp = add("record", cmd_record, "record samples to an MCAP file (msgpack, chunked, indexed)")
    sp.add_argument("-o", "--output", required=True, help="output .mcap file")
    sp.add_argument(
        "keyexpr", nargs="?", default="handover/**", help="key expression (default handover/**)"
    )
    sp.add_argument(
        "--flush-interval",
        type=float,
        default=0.5,
        help="seconds between chunk flushes: the most a SIGKILL can lose (default 0.5)",
    )
    sp.add_argument(
        "--duration", type=float, default=0.0, help="stop after this many seconds (0: at Ctrl-C)"
    )
    sp.add_argument("--force", action="store_true", help="overwrite an existing file")
    sp.add_argument(
        "--max-queue-mb",
        type=float,
        default=64.0,
        help="bound of the queue between zenoh and the writer, MiB (default 64); when the "
        "writer falls behind and it is full, samples are dropped, counted and logged",
    )
    sp.add_argument(
        "--wait",
        type=float,
        default=3.0,
        help="seconds to wait for the zenoh router before giving up (default 3)",
    )
    add_log_level(sp)

    sp = add(
        "replay",
        cmd_replay,
        "republish an MCAP log with its original timing; with no router there, it serves as "
        "the router itself",
    )
    sp.add_argument("file", help="the .mcap log")
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    g.add_argument(
        "--fast",
        action="store_true",
        help="as fast as possible, never dropping: reliable, blocking congestion control, and "
        "the end confirmed through the router",
    )
    sp.add_argument(
        "--keys", nargs="+", metavar="KEYEXPR", help="only these keys (zenoh * and ** allowed)"
    )
    sp.add_argument("--loop", action="store_true", help="start again at the end")
    sp.add_argument(
        "--wait",
        type=float,
        default=1.0,
        help="seconds to wait for a router at -e (default tcp/127.0.0.1:7447) before serving "
        "as the router there (default 1)",
    )
    sp.add_argument(
        "--wait-subscriber",
        type=float,
        default=5.0,
        metavar="SECONDS",
        help="wait up to this long for a subscriber to any of the log's keys before the first "
        "message (default 5; 0: start at once)",
    )
    sp.add_argument(
        "--linger",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="serving as the router: after the last message, stay up until the subscribers "
        "have left, at most this long (default 30: closing drops what a subscriber has not "
        "received yet, and on a loaded machine one was 39 messages behind after 2 s)",
    )
    sp.add_argument(
        "--stall-s",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="with --fast: how long a full queue may hold the replay back before zenoh closes "
        "that link and drops what it held (default 60; zenoh's own is 5). A router between "
        "has its own setting: a subscriber stalled past it loses its link there. The "
        "replay exits 1 if its link to the router closed before the end was confirmed",
    )
    add_log_level(sp)

    from handover.cli.look import add_view_args

    sp = add(
        "export",
        cmd_export,
        "convert a log for Foxglove: every message as JSON (--json), or the 3D view (--foxglove)",
        zenoh=False,
    )
    sp.add_argument("file", help="the .mcap log to convert")
    fmt = sp.add_mutually_exclusive_group()
    fmt.add_argument(
        "--json",
        action="store_true",
        help="every message, JSON message encoding (the default)",
    )
    fmt.add_argument(
        "--foxglove",
        action="store_true",
        help="the 3D channels of `handover viz` with Foxglove's schemas (SceneUpdate, "
        "FrameTransforms; protobuf) and the JSON plots",
    )
    sp.add_argument("-o", "--output", required=True, help="the .mcap file to write")
    add_view_args(sp)

    sp = add(
        "rerun",
        cmd_rerun,
        "run a log's sensor frames and arm state through the fusion and the planner offline "
        "(deterministic, no zenoh, in log time) and write their outputs as a new log",
        zenoh=False,
    )
    sp.add_argument(
        "file",
        nargs="?",
        metavar="LOG",
        help="the .mcap log: handover/sensors/*/body, arm/state, base/state and the "
        "fusion/calibration are read from it",
    )
    sp.add_argument(
        "-o",
        "--output",
        metavar="OUT",
        help="the .mcap to write: fusion/hands, arm/target, base/cmd, planner/status, events",
    )
    sp.add_argument(
        "--method",
        help="fusion method instead of the settings' (top, bottom, average, weighted, kalman)",
    )
    sp.add_argument(
        "--settings",
        metavar="FILE",
        help="TOML: rerun settings ([fusion], [planner], sim_scenario, planner_rate_hz, "
        "status_hz, heartbeat_hz, input_timeout_s, sensor_ids) or a fusion/planner service "
        "config (services/*/config.toml); required in practice: the defaults give the planner "
        "no box (a simulated log needs sim_scenario, a real one its planner's settings)",
    )
    g = sp.add_mutually_exclusive_group()
    g.add_argument(
        "--check-golden",
        action="store_true",
        help="rerun every golden log and diff it against its expected output (exit 1 on a "
        "difference); what the test suite does",
    )
    g.add_argument(
        "--update-golden",
        action="store_true",
        help="rerun every golden log and write the result as its expected output, printing "
        "what changed: the reviewed update after an intended change to fusion or planning",
    )
    g.add_argument(
        "--make-golden",
        action="store_true",
        help="make the golden input logs again (lockstep simulation, k4abt-json sample), "
        "then --update-golden",
    )
    sp.add_argument(
        "--golden-dir",
        default="tests/data/golden",
        help="where the golden logs are (default tests/data/golden)",
    )

    sp = add(
        "diff",
        cmd_diff,
        "compare two logs key by key (counts, timing, each field's numeric difference); "
        "exit 1 past the tolerance",
        zenoh=False,
    )
    sp.add_argument("a", metavar="A", help="the first .mcap (e.g. the expected)")
    sp.add_argument("b", metavar="B", help="the second .mcap")
    sp.add_argument(
        "--keys",
        nargs="+",
        metavar="KEYEXPR",
        help="only these keys (zenoh * and ** allowed); default every key of either log",
    )
    sp.add_argument(
        "--tol",
        nargs="+",
        metavar="TOL",
        help="absolute tolerance of numbers: VALUE for every field, FIELD=VALUE for fields "
        "whose path ends with FIELD (e.g. --tol 1e-9 weights=1e-3); default 0 (equal)",
    )
    sp.add_argument(
        "--time-tol-ms",
        type=float,
        default=0.0,
        help="how far the log times of paired messages may differ, ms (default 0)",
    )
    sp.add_argument(
        "-v", "--verbose", action="store_true", help="list every field, not only the differing"
    )
