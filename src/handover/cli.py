"""``handover``: one command for the services, the tools, the simulation and the benchmarks."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["main"]

log = logging.getLogger("handover")

EXIT_USAGE = 2


def _setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
    )


def _zenoh_settings(args: argparse.Namespace, base: object = None):  # type: ignore[no-untyped-def]
    from handover.transport.zenoh_config import ZenohSettings, settings_from_args

    return settings_from_args(args, base if isinstance(base, ZenohSettings) else None)


def _stop_event() -> threading.Event:
    from handover.transport.runtime import install_stop_signals

    stop = threading.Event()
    install_stop_signals(stop)
    return stop


# -- router -------------------------------------------------------------------------------------
def cmd_router(args: argparse.Namespace) -> int:
    from handover.transport.bus import open_session
    from handover.transport.zenoh_config import DEFAULT_ROUTER_ENDPOINT

    s = _zenoh_settings(args).merged(mode="router", connect=())
    if not s.listen:
        s = s.merged(listen=(DEFAULT_ROUTER_ENDPOINT,))
    stop = _stop_event()
    from handover.transport.runtime import SystemdNotifier

    notifier = SystemdNotifier()
    session = open_session(s)
    try:
        # hold a reference: zenoh undeclares a token whose Python object is collected
        token = session.liveliness().declare_token("handover/alive/router")
        log.info("zenoh router listening on %s", ", ".join(s.listen))
        notifier.ready("router listening on " + ", ".join(s.listen))
        while not stop.wait(0.5):
            notifier.watchdog(time.monotonic())
        token.undeclare()
    finally:
        notifier.stopping()
        session.close()
    return 0


# -- run ----------------------------------------------------------------------------------------
def cmd_run(args: argparse.Namespace) -> int:
    import handover.services  # noqa: F401  (registers the services)
    from handover.config import ConfigError, load_settings
    from handover.transport.bus import Bus

    try:
        settings, runner = load_settings(args.settings, args.set or ())
        zs = _zenoh_settings(args, settings.zenoh)
    except (ConfigError, ValueError) as exc:
        print(f"handover run: {exc}", file=sys.stderr)
        return EXIT_USAGE
    _setup_logging(settings.log_level)
    stop = _stop_event()
    try:
        bus = Bus(zs, settings.name, stop)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types; report and exit
        if stop.is_set():
            return 0
        print(f"handover run {settings.name}: cannot open zenoh session: {exc}", file=sys.stderr)
        return 1
    with bus:
        runner(settings, bus, stop)
    return 0


# -- record / replay / export ---------------------------------------------------------------
def cmd_record(args: argparse.Namespace) -> int:
    from handover.logs.recorder import Recorder
    from handover.transport.bus import Bus
    from handover.transport.runtime import SystemdNotifier

    _setup_logging(args.log_level)
    stop = _stop_event()
    out = Path(args.output)
    if out.exists() and not args.force:
        print(f"handover record: {out} exists (use --force to overwrite)", file=sys.stderr)
        return EXIT_USAGE
    with Bus(_zenoh_settings(args), "recorder", stop) as bus:
        bus.declare_alive("recorder")
        rec = Recorder(bus, out, args.keyexpr, flush_interval_s=args.flush_interval)
        log.info("recording %s into %s", args.keyexpr, out)
        notifier = SystemdNotifier()
        notifier.ready(f"recording {args.keyexpr} into {out}")
        if args.duration:
            threading.Timer(args.duration, stop.set).start()
        try:
            stats = rec.run(stop, on_tick=notifier.watchdog)
        finally:
            notifier.stopping()
    print(json.dumps({"file": str(out), "written": stats.written, "dropped": stats.dropped}))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from handover.logs.replay import replay
    from handover.transport.bus import open_session

    _setup_logging(args.log_level)
    path = Path(args.file)
    if not path.is_file():
        print(f"handover replay: no such file {path}", file=sys.stderr)
        return EXIT_USAGE
    stop = _stop_event()
    session = open_session(_zenoh_settings(args), stop)
    try:
        stats = replay(
            session,
            path,
            rate=None if args.fast else args.rate,
            keys=args.keys,
            loop=args.loop,
            stop=stop,
        )
    finally:
        session.close()
    print(
        json.dumps(
            {
                "published": stats.published,
                "skipped": stats.skipped,
                "loops": stats.loops,
                "truncated": stats.truncated,
            }
        )
    )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from handover.logs.export import export_json

    if not args.json:
        print("handover export: choose an output encoding (only --json exists)", file=sys.stderr)
        return EXIT_USAGE
    stats = export_json(Path(args.file), Path(args.output))
    print(
        json.dumps(
            {"written": stats.written, "skipped": stats.skipped, "truncated_input": stats.truncated}
        )
    )
    return 0


# -- look --------------------------------------------------------------------------------------
def cmd_monitor(args: argparse.Namespace) -> int:
    from handover.tools.monitor import Monitor
    from handover.transport.bus import Bus

    _setup_logging("WARNING")
    stop = _stop_event()
    with Bus(_zenoh_settings(args), "monitor", stop) as bus:
        mon = Monitor(bus, args.keyexpr)
        if args.once:
            stop.wait(args.once)
            print(mon.render())
        else:
            mon.run(stop, period_s=args.period, clear=not args.no_clear)
    return 0


def cmd_echo(args: argparse.Namespace) -> int:
    from handover import codec
    from handover.keys import message_type_for
    from handover.transport.bus import Bus, RawSample

    _setup_logging("WARNING")
    stop = _stop_event()
    seen = 0
    lock = threading.Lock()

    def show(s: RawSample) -> None:
        nonlocal seen
        cls = message_type_for(s.key)
        if cls is None:
            line = {"key": s.key, "bytes": len(s.payload), "error": "unknown key"}
        else:
            try:
                line = {"key": s.key, **codec.to_plain(codec.decode(cls, s.payload))}
            except codec.DecodeError as exc:
                line = {"key": s.key, "bytes": len(s.payload), "error": str(exc)}
        with lock:
            print(json.dumps(line), flush=True)
            seen += 1
            if args.count and seen >= args.count:
                stop.set()

    with Bus(_zenoh_settings(args), "echo", stop) as bus:
        bus.subscribe(args.keyexpr, None, mode="fifo", depth=10_000, wake=False, on_sample=show)
        stop.wait(args.timeout if args.timeout else None)
    return 0 if (not args.count or seen >= args.count) else 1


def cmd_config(args: argparse.Namespace) -> int:
    import handover.services  # noqa: F401  (registers the services)
    from handover.config import ConfigError, effective_settings_toml, load_settings

    try:
        settings, _ = load_settings(args.settings, args.set or ())
    except ConfigError as exc:
        print(f"handover config: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(effective_settings_toml(settings), end="")
    return 0


def cmd_keys(args: argparse.Namespace) -> int:
    from handover.keys import KEYS

    for k in KEYS:
        name = k.message.__name__ if k.message else "(liveliness)"
        print(f"{k.pattern:38} {name:14} {k.rate:28} {k.publisher:14} {k.doc}")
    return 0


def cmd_estop(args: argparse.Namespace) -> int:
    from handover.keys import ARM_ESTOP
    from handover.msgs import EStop
    from handover.transport.bus import Bus

    stop = threading.Event()
    with Bus(_zenoh_settings(args), "estop", stop) as bus:
        pub = bus.publisher(ARM_ESTOP, EStop, block=True)
        time.sleep(0.3)  # let the publisher's declaration reach the router before the put
        pub.put(EStop(stamp_ns=time.time_ns(), engaged=not args.release, reason=args.reason))
    print("e-stop " + ("released" if args.release else "ENGAGED"))
    return 0


# -- parser --------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from handover.transport.zenoh_config import add_zenoh_args

    p = argparse.ArgumentParser(
        prog="handover",
        description="Robot-to-human bimanual handover with multi-sensor fusion "
        "(zenoh services, simulation, tools, benchmarks).",
    )
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    def add(
        name: str, fn: Callable[[argparse.Namespace], int], help_: str, zenoh: bool = True
    ) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(fn=fn)
        if zenoh:
            add_zenoh_args(sp)
        return sp

    sp = add(
        "router", cmd_router, "run a zenoh router in this process (default tcp/127.0.0.1:7447)"
    )

    sp = add(
        "run",
        cmd_run,
        "run one service from a settings file or a built-in instance name "
        "(kinect_top, kinect_bottom, fusion, planner, arm_ctrl, world)",
    )
    sp.add_argument(
        "settings",
        help="settings TOML file (its 'service' field picks the service) or built-in instance name",
    )
    sp.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a setting, e.g. --set fusion.method=kalman (repeatable)",
    )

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
    sp.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds")
    sp.add_argument("--force", action="store_true", help="overwrite an existing file")
    sp.add_argument("--log-level", default="INFO")

    sp = add("replay", cmd_replay, "republish an MCAP log with its original timing")
    sp.add_argument("file")
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    g.add_argument("--fast", action="store_true", help="as fast as possible, never dropping")
    sp.add_argument(
        "--keys", nargs="+", metavar="KEYEXPR", help="only these keys (zenoh * and ** allowed)"
    )
    sp.add_argument("--loop", action="store_true", help="start again at the end")
    sp.add_argument("--log-level", default="INFO")

    sp = add(
        "export", cmd_export, "convert a log to JSON message encoding (for Foxglove)", zenoh=False
    )
    sp.add_argument("file")
    sp.add_argument("--json", action="store_true", help="JSON message encoding")
    sp.add_argument("-o", "--output", required=True)

    sp = add(
        "monitor",
        cmd_monitor,
        "live view: keys, rates, ages, sizes, alive services, weights, planner",
    )
    sp.add_argument("keyexpr", nargs="?", default="handover/**")
    sp.add_argument("--period", type=float, default=1.0, help="refresh period in s")
    sp.add_argument(
        "--once", type=float, metavar="SECONDS", help="collect for SECONDS, print once, exit"
    )
    sp.add_argument(
        "--no-clear", action="store_true", help="do not clear the screen between frames"
    )

    sp = add("echo", cmd_echo, "print decoded messages on a key expression as JSON lines")
    sp.add_argument("keyexpr")
    sp.add_argument("-n", "--count", type=int, default=0, help="exit after N messages")
    sp.add_argument("--timeout", type=float, default=0.0, help="exit after this many seconds")

    add("keys", cmd_keys, "list every key, its message and its rate", zenoh=False)

    sp = add(
        "config", cmd_config, "print the full effective settings of a service (TOML)", zenoh=False
    )
    sp.add_argument("settings", help="settings TOML file or built-in instance name")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a setting")

    sp = add("estop", cmd_estop, "engage (default) or release the arm e-stop")
    sp.add_argument("--release", action="store_true")
    sp.add_argument("--reason", default="operator")

    _add_late_commands(sub, add)
    return p


def _add_late_commands(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
    add: Callable[..., argparse.ArgumentParser],
) -> None:
    """Commands defined by the simulation, calibration and benchmark modules."""
    from handover import cli_more

    cli_more.register(add)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc: int = args.fn(args)
    except KeyboardInterrupt:
        return 130
    return rc


if __name__ == "__main__":
    sys.exit(main())
