"""What every command shares: user errors, logging, signals, zenoh flags, sessions for tools."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from handover.transport.bus import Bus
from handover.transport.zenoh_config import ZenohSettings, settings_from_args

__all__ = [
    "EXIT_FAIL",
    "EXIT_USAGE",
    "LOG_LEVELS",
    "Add",
    "UsageError",
    "add_log_level",
    "csv_ints",
    "csv_strs",
    "open_tool_bus",
    "output_file",
    "positive_float",
    "register_services",
    "setup_logging",
    "stop_event",
    "zenoh_settings",
]

#: Bad input, bad settings, something missing: one line on stderr, never a traceback.
EXIT_USAGE = 2
#: The command ran and failed (a handover that did not succeed, a diff past tolerance).
EXIT_FAIL = 1
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")

#: ``add(name, fn, help, zenoh=True) -> parser``: how a command family adds its commands.
Add = Callable[..., argparse.ArgumentParser]


class UsageError(Exception):
    """A user error: :func:`handover.cli.main` prints ``handover CMD: message`` and exits 2."""

    def __init__(self, message: str, exit_code: int = EXIT_USAGE) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def output_file(path_text: str, what: str = "output file") -> Path:
    """A file path the command can write (it may exist); :class:`UsageError` in one line when
    its directory does not exist or it is a directory. Checked before the work, not after."""
    path = Path(path_text)
    if path.is_dir():
        raise UsageError(f"{path} is a directory: give a file name for the {what}")
    if not path.parent.is_dir():
        raise UsageError(f"no such directory {path.parent} for the {what} {path.name}")
    return path


def register_services(simulation: bool = True) -> None:
    """Register the services with :mod:`handover.config` (and the simulated world's)."""
    import handover.services

    if simulation:
        import handover.sim.world_service  # noqa: F401  (registers "world")


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
    )


def add_log_level(parser: argparse.ArgumentParser, default: str = "INFO") -> None:
    parser.add_argument(
        "--log-level",
        default=default,
        type=str.upper,
        choices=LOG_LEVELS,
        help=f"log verbosity (default {default})",
    )


def stop_event() -> threading.Event:
    """An event set by SIGINT / SIGTERM that remembers when (a :class:`StopRequest`)."""
    from handover.transport.runtime import StopRequest, install_stop_signals

    stop = StopRequest()
    install_stop_signals(stop)
    return stop


def zenoh_settings(args: argparse.Namespace, base: ZenohSettings | None = None) -> ZenohSettings:
    from pydantic import ValidationError

    from handover.config import format_validation_error

    try:
        return settings_from_args(args, base)
    except ValidationError as exc:  # a bad -e/-l/-m: say which and why, in one line
        lines = format_validation_error(exc, "zenoh flags").splitlines()
        raise UsageError("; ".join(ln.strip() for ln in lines)) from None
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[0]) from None


def open_tool_bus(
    args: argparse.Namespace,
    name: str,
    stop: threading.Event,
    *,
    wait_s: float = 3.0,
    settings: ZenohSettings | None = None,
    router_fallback: bool = False,
) -> Bus:
    """A zenoh session for a tool (monitor, echo, record, estop...): unlike a service, a tool
    does not wait forever for a router; it says where it looked and how to start one.

    ``router_fallback``: when no router answers within ``wait_s``, open this session as the
    router itself, listening where the tool looked (default ``tcp/127.0.0.1:7447``), and say so
    on stderr; ``bus.settings.mode`` is then ``"router"``.
    """
    import zenoh

    from handover.transport.bus import open_session
    from handover.transport.zenoh_config import DEFAULT_ROUTER_ENDPOINT

    zs = settings or zenoh_settings(args)
    try:
        session = open_session(zs, stop, max_wait_s=wait_s)
    except zenoh.ZError:
        where = ", ".join(zs.connect) or "(no endpoint)"
        if not router_fallback or zs.mode != "client":
            raise UsageError(
                f"no zenoh router reachable at {where} after {wait_s:g} s: start one with "
                "`handover router` (or `handover up`), or point -e/--connect at yours"
            ) from None
        listen = tuple(zs.listen) or tuple(zs.connect) or (DEFAULT_ROUTER_ENDPOINT,)
        zs = zs.merged(mode="router", connect=(), listen=listen)
        try:
            session = open_session(zs)
        except zenoh.ZError as exc:
            raise UsageError(
                f"no zenoh router answered at {where} within {wait_s:g} s, and this {name} "
                f"cannot listen on {', '.join(listen)} itself ({str(exc).splitlines()[0]})"
            ) from None
        print(
            f"handover {name}: no zenoh router answered at {where} within {wait_s:g} s; "
            f"serving as the router myself, listening on {', '.join(listen)} "
            f"(connect with -e {listen[0]})",
            file=sys.stderr,
            flush=True,
        )
    return Bus(zs, name, stop, session=session, owns_session=True)


def csv_ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


def csv_strs(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v
