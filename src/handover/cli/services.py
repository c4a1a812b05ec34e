"""``router``, ``run``, ``config``, ``keys``, ``estop``: the services and what they speak."""

from __future__ import annotations

import argparse
import logging
import sys
import time

from handover.cli.common import (
    EXIT_USAGE,
    Add,
    UsageError,
    open_tool_bus,
    register_services,
    setup_logging,
    stop_event,
    zenoh_settings,
)

__all__ = ["register"]

log = logging.getLogger("handover")


def cmd_router(args: argparse.Namespace) -> int:
    import zenoh

    from handover.keys import alive_key
    from handover.transport.bus import Bus, open_session
    from handover.transport.links import TransportWatch
    from handover.transport.runtime import HealthReporter, SystemdNotifier
    from handover.transport.zenoh_config import DEFAULT_ROUTER_ENDPOINT

    s = zenoh_settings(args).merged(mode="router", connect=())
    if not s.listen:
        s = s.merged(listen=(DEFAULT_ROUTER_ENDPOINT,))
    setup_logging(args.log_level)
    stop = stop_event()
    notifier = SystemdNotifier()
    _realtime("router", args.realtime_priority)
    try:
        session = open_session(s)
    except zenoh.ZError as exc:
        raise UsageError(
            f"cannot listen on {', '.join(s.listen)} ({str(exc).splitlines()[0]}): is another "
            "router already running there? Choose another with -l tcp/127.0.0.1:PORT"
        ) from None
    try:
        # hold a reference: zenoh undeclares a token whose Python object is collected
        _realtime("router", args.realtime_priority)  # zenoh's threads, started with the session
        token = session.liveliness().declare_token(alive_key("router"))
        # sessions opened and closed since start, from zenoh's transport events
        events = TransportWatch(session, history=True)
        bus = Bus(s, "router", stop, session=session, owns_session=False)
        health = HealthReporter(bus, "router")
        log.info("zenoh router listening on %s", ", ".join(s.listen))
        notifier.ready("router listening on " + ", ".join(s.listen))
        while not stop.wait(0.2):
            now = time.monotonic()
            notifier.watchdog(now)
            if health.due(now):
                kinds = [str(t.whatami).lower() for t in session.info.transports()]
                gauges = {
                    f"{w}s": float(sum(k.endswith(w) for k in kinds))
                    for w in ("client", "peer", "router")
                }
                health.publish(
                    now,
                    "ok",
                    f"listening on {', '.join(s.listen)}; {len(kinds)} sessions connected",
                    {
                        **dict(bus.counters),
                        "sessions_opened": events.opened,
                        "sessions_closed": events.closed,
                    },
                    gauges,
                )
        bus.close()
        events.close()
        token.undeclare()
    finally:
        notifier.stopping()
        session.close()
    return 0


def _realtime(name: str, priority: int) -> None:
    from handover.transport.realtime import RealtimeError, apply_realtime_priority

    try:
        n = apply_realtime_priority(priority)
    except RealtimeError as exc:
        raise UsageError(f"{name} cannot start: {exc}") from None
    if n:
        log.info("%s: %d threads under SCHED_FIFO, priority %d", name, n, priority)


def cmd_run(args: argparse.Namespace) -> int:
    from handover.config import ConfigError, load_settings
    from handover.transport.bus import Bus
    from handover.transport.runtime import ServiceStartError

    register_services()
    try:
        settings, runner = load_settings(args.settings, args.set or ())
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    try:
        settings.preflight()
    except ValueError as exc:
        raise UsageError(f"{settings.name} cannot start: {exc}") from None
    zs = zenoh_settings(args, settings.zenoh)
    setup_logging(args.log_level or settings.log_level)
    stop = stop_event()
    _realtime(settings.name, settings.realtime_priority)  # before zenoh starts its threads
    try:
        bus = Bus(zs, settings.name, stop)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types; report and exit
        if stop.is_set():
            return 0
        print(f"handover run {settings.name}: cannot open zenoh session: {exc}", file=sys.stderr)
        return 1
    _realtime(settings.name, settings.realtime_priority)  # ...and any it had already
    with bus:
        try:
            runner(settings, bus, stop)
        except ServiceStartError as exc:
            print(f"handover run: {exc}", file=sys.stderr)
            return EXIT_USAGE
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    from handover.config import ConfigError, effective_settings_toml, load_settings

    register_services()
    try:
        settings, _ = load_settings(args.settings, args.set or ())
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    print(effective_settings_toml(settings), end="")
    return 0


def cmd_keys(args: argparse.Namespace) -> int:
    from handover.keys import KEYS

    rows = [
        (k.pattern, k.message.__name__ if k.message else "(liveliness)", k.rate, k.publisher)
        for k in KEYS
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for row, k in zip(rows, KEYS, strict=True):
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + "  " + k.doc)
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    import json

    from handover.logs.registry import json_schema_bytes
    from handover.tools.schema_doc import find_key, key_markdown, messages_markdown

    if args.key is None:
        if args.json:
            raise UsageError("--json needs a KEY (one message's JSON Schema)")
        print(messages_markdown(), end="")
        return 0
    try:
        info = find_key(args.key)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        if info.message is None:
            raise UsageError(f"{info.pattern} is a liveliness token: it has no payload schema")
        print(json.dumps(json.loads(json_schema_bytes(info.message)), indent=2))
    else:
        print(key_markdown(info), end="")
    return 0


def cmd_estop(args: argparse.Namespace) -> int:
    from handover.keys import ARM_ESTOP
    from handover.msgs import EStop

    stop = stop_event()
    with open_tool_bus(args, "estop", stop) as bus:
        pub = bus.publisher(ARM_ESTOP, EStop, block=True)
        time.sleep(0.3)  # let the publisher's declaration reach the router before the put
        pub.put(EStop(stamp_ns=time.time_ns(), engaged=not args.release, reason=args.reason))
    print("e-stop " + ("released" if args.release else "ENGAGED"))
    return 0


def register(add: Add) -> None:
    from handover.cli.common import add_log_level

    sp = add(
        "router", cmd_router, "run a zenoh router in this process (default tcp/127.0.0.1:7447)"
    )
    add_log_level(sp)
    sp.add_argument(
        "--realtime-priority",
        type=int,
        default=0,
        metavar="N",
        help="SCHED_FIFO priority of the router's threads, 1-49 (a real cell: 30, as its "
        "unit sets); 0 (default): ordinary scheduling",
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
    sp.add_argument(
        "--log-level",
        type=str.upper,
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="log verbosity (default: the settings' log_level)",
    )

    sp = add(
        "config", cmd_config, "print the full effective settings of a service (TOML)", zenoh=False
    )
    sp.add_argument("settings", help="settings TOML file or built-in instance name")
    sp.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a setting (repeatable)"
    )

    add("keys", cmd_keys, "list every key, its message and its rate", zenoh=False)

    sp = add(
        "schema",
        cmd_schema,
        "print a message's schema: every field with type, dtype, shape, unit, range "
        "(no KEY: all of docs/messages.md)",
        zenoh=False,
    )
    sp.add_argument(
        "key",
        nargs="?",
        metavar="KEY",
        help="a key (handover/sensors/top/body), a key pattern as `handover keys` lists it, or "
        "a message name (BodyFrame); omitted: every message, the health counters",
    )
    g = sp.add_mutually_exclusive_group()
    g.add_argument(
        "--markdown",
        action="store_true",
        help="Markdown (the default): handover schema --markdown > docs/messages.md",
    )
    g.add_argument("--json", action="store_true", help="the JSON Schema (as in MCAP channels)")

    sp = add("estop", cmd_estop, "engage (default) or release the arm e-stop")
    sp.add_argument("--release", action="store_true", help="release instead of engaging")
    sp.add_argument("--reason", default="operator", help="why, for the log (default operator)")
