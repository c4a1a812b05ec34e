"""Zenoh session settings: one place for the flags, the env vars and the config file.

Follows the zenoh examples' conventions: ``--mode/-m``, ``--connect/-e``, ``--listen/-l``,
``--config/-c``, ``--no-multicast-scouting`` (multicast scouting is off unless asked for).
Precedence, lowest first: built-in defaults, the ``[zenoh]`` table of a service's settings
file, ``HANDOVER_ZENOH_*`` environment variables, command-line flags.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = [
    "DEFAULT_ROUTER_ENDPOINT",
    "SHM_OPTIMIZATION",
    "ZenohSettings",
    "add_zenoh_args",
    "settings_from_args",
]

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
#: zenoh's implicit shared-memory transport for payloads ≥ 3 kB between processes of one host
#: (``--cfg`` key). The bytes then live in the publisher's pool: a publisher that exits loses
#: what its subscribers still have queued, so ``handover replay`` turns it off.
SHM_OPTIMIZATION = "transport/shared_memory/transport_optimization/enabled"
_ENDPOINT_SCHEMES = ("tcp/", "tls/", "udp/", "quic/", "unixsock-stream/", "ws/")

ENV_PREFIX = "HANDOVER_ZENOH_"


class ZenohSettings(BaseModel):
    """How a service joins the zenoh network."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    #: ``client`` (default) talks through the router; ``peer`` also links peers directly and
    #: then needs a routable ``listen`` endpoint; ``router`` is what ``handover router`` runs.
    mode: Literal["client", "peer", "router"] = "client"
    connect: tuple[str, ...] = (DEFAULT_ROUTER_ENDPOINT,)
    listen: tuple[str, ...] = ()
    #: A zenoh JSON5 config file applied first; the fields above override it.
    config_file: Path | None = None
    multicast_scouting: bool = False
    #: Extra ``key = json5 value`` pairs inserted last (e.g. TLS paths), as in zenoh's ``--cfg``.
    extra: dict[str, str] = Field(default_factory=dict)

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for ep in v:
            if not ep.startswith(_ENDPOINT_SCHEMES):
                raise ValueError(
                    f"endpoint {ep!r} has no known scheme; use one of "
                    f"{', '.join(s.rstrip('/') for s in _ENDPOINT_SCHEMES)} "
                    f"(e.g. {DEFAULT_ROUTER_ENDPOINT})"
                )
        return v

    @field_validator("config_file")
    @classmethod
    def _exists(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError(f"zenoh config file {v} does not exist")
        return v

    def merged(self, **changes: Any) -> ZenohSettings:
        data = self.model_dump()
        data.update({k: v for k, v in changes.items() if v is not None})
        return ZenohSettings.model_validate(data)

    def to_args(self) -> list[str]:
        """The command-line flags that give these settings to another process (the inverse
        of :func:`settings_from_args`). Flags only add endpoints: an empty ``listen`` leaves
        whatever the other process's settings file or ``HANDOVER_ZENOH_LISTEN`` says, and an
        empty ``connect`` cannot be said at all (no ``-e`` means the default router)."""
        if not self.connect:
            raise ValueError(
                "settings with no connect endpoint cannot be given as flags: without -e a "
                f"process connects to {DEFAULT_ROUTER_ENDPOINT}"
            )
        argv = ["-m", self.mode]
        for ep in self.connect:
            argv += ["-e", ep]
        for ep in self.listen:
            argv += ["-l", ep]
        if self.config_file is not None:
            argv += ["-c", str(self.config_file)]
        argv.append(
            "--multicast-scouting" if self.multicast_scouting else "--no-multicast-scouting"
        )
        for k, v in self.extra.items():
            argv += ["--cfg", f"{k}:{v}"]
        return argv

    def to_json5_pairs(self) -> list[tuple[str, str]]:
        """``(path, json5 value)`` pairs for ``zenoh.Config.insert_json5``."""
        pairs: list[tuple[str, str]] = [
            ("mode", json.dumps(self.mode)),
            ("scouting/multicast/enabled", json.dumps(self.multicast_scouting)),
            # HLC timestamps on every sample: the recorder keeps them as publish times.
            ("timestamping/enabled", json.dumps(True)),
        ]
        if self.connect:
            pairs.append(("connect/endpoints", json.dumps(list(self.connect))))
        if self.listen:
            pairs.append(("listen/endpoints", json.dumps(list(self.listen))))
        pairs.extend(self.extra.items())
        return pairs


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """The zenoh flags every command shares."""
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "--mode",
        "-m",
        choices=("client", "peer", "router"),
        help="zenoh session mode (default: client)",
    )
    g.add_argument(
        "--connect",
        "-e",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default: {DEFAULT_ROUTER_ENDPOINT})",
    )
    g.add_argument(
        "--listen",
        "-l",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on, repeatable",
    )
    g.add_argument(
        "--config",
        "-c",
        type=Path,
        metavar="FILE",
        dest="zenoh_config",
        help="zenoh JSON5 configuration file",
    )
    g.add_argument(
        "--no-multicast-scouting",
        action="store_true",
        help="disable multicast scouting (already the default)",
    )
    g.add_argument(
        "--multicast-scouting",
        action="store_true",
        help="enable multicast scouting (off by default; explicit endpoints are safer)",
    )
    g.add_argument(
        "--cfg",
        action="append",
        metavar="KEY:JSON5",
        help="extra zenoh config entry, e.g. 'transport/link/tx/lease:3000'",
    )


def _from_env(env: Mapping[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if v := env.get(ENV_PREFIX + "MODE"):
        out["mode"] = v
    if v := env.get(ENV_PREFIX + "CONNECT"):
        out["connect"] = tuple(s.strip() for s in v.split(",") if s.strip())
    if v := env.get(ENV_PREFIX + "LISTEN"):
        out["listen"] = tuple(s.strip() for s in v.split(",") if s.strip())
    if v := env.get(ENV_PREFIX + "CONFIG"):
        out["config_file"] = Path(v)
    return out


def settings_from_args(
    args: argparse.Namespace,
    base: ZenohSettings | None = None,
    env: Mapping[str, str] | None = None,
) -> ZenohSettings:
    """Apply env vars then CLI flags over ``base`` (a settings file's ``[zenoh]`` table)."""
    s = (base or ZenohSettings()).merged(**_from_env(os.environ if env is None else env))
    extra = dict(s.extra)
    for item in getattr(args, "cfg", None) or []:
        k, sep, v = item.partition(":")
        if not sep or not k:
            raise ValueError(f"--cfg expects KEY:JSON5VALUE, got {item!r}")
        extra[k] = v
    multicast = None
    if getattr(args, "multicast_scouting", False):
        multicast = True
    if getattr(args, "no_multicast_scouting", False):
        multicast = False
    return s.merged(
        mode=getattr(args, "mode", None),
        connect=tuple(args.connect) if getattr(args, "connect", None) else None,
        listen=tuple(args.listen) if getattr(args, "listen", None) else None,
        config_file=getattr(args, "zenoh_config", None),
        multicast_scouting=multicast,
        extra=extra,
    )
