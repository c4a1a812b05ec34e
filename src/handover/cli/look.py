"""``monitor``, ``echo``, ``viz``: watching the cell (from a laptop: subscribe only)."""

from __future__ import annotations

import argparse
import json
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from handover.cli.common import (
    Add,
    UsageError,
    add_log_level,
    csv_strs,
    open_tool_bus,
    positive_float,
    setup_logging,
    stop_event,
)

if TYPE_CHECKING:
    from handover.msgs import Calibration
    from handover.viz.scene import SceneBuilder, SceneSettings
    from handover.viz.server import VizServer

__all__ = ["register"]

#: The cell's sensors (the fusion's default ``sensor_ids``): ``viz`` advertises their skeletons
#: up front unless told others.
CELL_SENSORS = ("top", "bottom")


def cmd_monitor(args: argparse.Namespace) -> int:
    from handover.tools.monitor import Monitor

    setup_logging("WARNING")
    stop = stop_event()
    with open_tool_bus(args, "monitor", stop) as bus:
        mon = Monitor(bus, args.keyexpr)
        if args.once:
            stop.wait(args.once)
            print(mon.render(color=False))
        else:
            mon.run(stop, period_s=args.period, clear=not args.no_clear)
    return 0


def cmd_echo(args: argparse.Namespace) -> int:
    from handover import codec
    from handover.keys import message_type_for
    from handover.transport.bus import RawSample

    setup_logging("WARNING")
    stop = stop_event()
    seen = 0
    lock = threading.Lock()

    def show(s: RawSample) -> None:
        nonlocal seen
        if args.count and seen >= args.count:
            return  # more may arrive while the main thread stops the session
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

    with open_tool_bus(args, "echo", stop) as bus:
        bus.subscribe(args.keyexpr, None, mode="fifo", depth=10_000, wake=False, on_sample=show)
        stop.wait(args.timeout if args.timeout else None)
    return 0 if (not args.count or seen >= args.count) else 1


def _box_size(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected three numbers in metres, e.g. 0.45,0.35,0.25; got {text!r}"
        ) from None
    if len(values) != 3 or not all(v > 0 for v in values):
        raise argparse.ArgumentTypeError(
            f"expected three positive numbers in metres, e.g. 0.45,0.35,0.25; got {text!r}"
        )
    return values[0], values[1], values[2]


def load_view_calibration(path_text: str | None) -> Calibration | None:
    """``--calibration FILE`` as a calibration, or a one-line error saying why not."""
    if path_text is None:
        return None
    from handover.adapters.calibration.file import load_calibration_file

    try:
        return load_calibration_file(Path(path_text))
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[0]) from None


def view_settings(args: argparse.Namespace) -> SceneSettings:
    from handover.viz.scene import SceneSettings

    return SceneSettings(scene_hz=args.scene_hz, box_size_m=args.box_size)


def make_scene_builder(
    settings: SceneSettings, calibration: Calibration | None
) -> Callable[[], SceneBuilder]:
    """A factory of scene builders sharing one Baxter model (parsed once)."""
    from handover.robot.model import build_dual_arm_model
    from handover.viz.scene import SceneBuilder

    model = build_dual_arm_model()

    def make() -> SceneBuilder:
        return SceneBuilder(
            model,
            settings,
            calibration=calibration,
            calibration_fixed=calibration is not None,
        )

    return make


def add_view_args(sp: argparse.ArgumentParser) -> None:
    """What ``viz`` and ``export --foxglove`` share: how the scene is made."""
    sp.add_argument(
        "--calibration",
        metavar="FILE",
        help="calibration JSON that places the sensors (default: the fusion's, from "
        "handover/fusion/calibration on the bus or in the log)",
    )
    sp.add_argument(
        "--scene-hz",
        type=positive_float,
        default=30.0,
        help="most updates per second of the arms, box, hands and /tf (default 30)",
    )
    sp.add_argument(
        "--box-size",
        type=_box_size,
        default=(0.45, 0.35, 0.25),
        metavar="L,D,H",
        help="the carried box in metres: between the grippers, depth, height "
        "(default 0.45,0.35,0.25, the scenario's)",
    )


def cmd_viz(args: argparse.Namespace) -> int:
    from handover.viz.server import scan_log, serve_bus, serve_log

    setup_logging(args.log_level)
    calibration = load_view_calibration(args.calibration)
    settings = view_settings(args)
    log_path = None
    if args.log is not None:
        from handover.logs.mcap_io import check_mcap_file

        log_path = Path(args.log)
        try:
            check_mcap_file(log_path)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        summary = scan_log(log_path)
        if summary.decodable == 0:
            raise UsageError(
                f"{log_path} holds no handover messages (a `handover export --foxglove` "
                "file? Foxglove opens those directly)"
            )
        if calibration is None and summary.calibrations == 0:
            print(
                f"handover viz: {log_path} has no handover/fusion/calibration: the skeletons and "
                "frusta need --calibration FILE",
                file=sys.stderr,
            )
    make_builder = make_scene_builder(settings, calibration)
    skeletons = (
        tuple(args.sensors)
        if args.sensors
        else tuple(s.sensor_id for s in calibration.sensors)
        if calibration is not None
        else CELL_SENSORS
    )
    stop = stop_event()
    if log_path is not None:
        with _start_viz_server(args, skeletons) as server:
            if not args.no_wait:
                print("handover viz: the log starts when a viewer subscribes", flush=True)
            timer = threading.Timer(args.duration, stop.set) if args.duration else None
            if timer is not None:
                timer.start()
            stats = serve_log(
                log_path,
                server,
                make_builder,
                stop,
                rate=args.rate,
                loop=args.loop,
                wait_for_viewer=not args.no_wait,
            )
            if not stop.is_set():
                # The viewer keeps the last scene while the server is up: stay until asked.
                print("handover viz: log played; serving until Ctrl-C", flush=True)
                stop.wait()
            if timer is not None:
                timer.cancel()
    else:
        # The bus first: no router, one line and no server started for nothing.
        with (
            open_tool_bus(args, "viz", stop, wait_s=args.wait) as bus,
            _start_viz_server(args, skeletons) as server,
        ):
            stats = serve_bus(bus, server, make_builder(), stop, duration_s=args.duration)
    print(json.dumps({"sent": stats.sent, "left_out": stats.left_out, "skipped": stats.skipped}))
    return 0


def _start_viz_server(args: argparse.Namespace, skeletons: tuple[str, ...]) -> VizServer:
    from handover.viz.server import VizServer

    try:
        server = VizServer(args.ws_host, args.ws_port, skeleton_sensors=skeletons)
    except RuntimeError as exc:
        raise UsageError(
            f"cannot serve on {args.ws_host}:{args.ws_port} ({str(exc).splitlines()[0]}); "
            "choose another --ws-port"
        ) from None
    print(
        f"handover viz: Foxglove WebSocket server on {server.url} "
        "(Foxglove: Open connection > Foxglove WebSocket)",
        flush=True,
    )
    return server


def register(add: Add) -> None:
    sp = add(
        "monitor",
        cmd_monitor,
        "live view: keys, rates, ages, sizes, alive services (SIMULATED ones marked), "
        "weights, planner",
    )
    sp.add_argument(
        "keyexpr", nargs="?", default="handover/**", help="keys to watch (default handover/**)"
    )
    sp.add_argument("--period", type=float, default=1.0, help="refresh period in s (default 1)")
    sp.add_argument(
        "--once", type=float, metavar="SECONDS", help="collect for SECONDS, print once, exit"
    )
    sp.add_argument(
        "--no-clear", action="store_true", help="do not clear the screen between frames"
    )

    sp = add("echo", cmd_echo, "print decoded messages on a key expression as JSON lines")
    sp.add_argument("keyexpr", help="zenoh key expression, e.g. 'handover/fusion/hands'")
    sp.add_argument("-n", "--count", type=int, default=0, help="exit after N messages")
    sp.add_argument(
        "--timeout", type=float, default=0.0, help="exit after this many seconds (0: never)"
    )

    sp = add(
        "viz",
        cmd_viz,
        "live 3D view: a Foxglove WebSocket server fed from the bus (or a log): skeletons, "
        "fused hands, box, arms, frusta, transforms, weights, planner state",
    )
    sp.add_argument(
        "log",
        nargs="?",
        help="an MCAP log to serve instead of the bus, re-logged in its own time",
    )
    sp.add_argument(
        "--ws-host",
        default="127.0.0.1",
        help="address the WebSocket server binds (default 127.0.0.1: a viewer on this host)",
    )
    sp.add_argument(
        "--ws-port",
        type=int,
        default=8765,
        help="WebSocket port (default 8765, Foxglove's; 0: any free port)",
    )
    add_view_args(sp)
    sp.add_argument(
        "--rate", type=positive_float, default=1.0, help="log: time scale (2 = twice as fast)"
    )
    sp.add_argument(
        "--sensors",
        type=csv_strs,
        default=None,
        metavar="ID,ID",
        help="sensors whose skeleton channels are advertised before any viewer connects "
        "(default: those of --calibration, else the cell's top,bottom); another sensor's "
        "channel is made when its first frame comes",
    )
    sp.add_argument("--loop", action="store_true", help="log: start again at the end")
    sp.add_argument(
        "--no-wait",
        action="store_true",
        help="log: start at once, not when a viewer first subscribes",
    )
    sp.add_argument(
        "--duration", type=float, default=0.0, help="stop after this many seconds (0: at Ctrl-C)"
    )
    sp.add_argument(
        "--wait",
        type=float,
        default=3.0,
        help="seconds to wait for the zenoh router before giving up (default 3)",
    )
    add_log_level(sp, default="WARNING")
