"""Service settings: TOML files validated by pydantic when loaded.

Every settings file names its ``service`` kind; ``handover run FILE`` picks the service from it.
A bare instance name (``handover run fusion``) uses that instance's built-in settings, which are
the same as ``services/<name>/config.toml`` in the repository (a test keeps them equal).
Unknown keys are errors, and every error names the file and the field.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from handover.transport.realtime import MAX_PRIORITY
from handover.transport.zenoh_config import ZenohSettings

__all__ = [
    "DEPLOYMENTS",
    "ConfigError",
    "Deployment",
    "ServiceSettings",
    "apply_overrides",
    "dump_toml",
    "effective_settings_toml",
    "format_validation_error",
    "load_settings",
    "parse_override",
    "register_service",
    "registered_instances",
    "registered_services",
]

S = TypeVar("S", bound="ServiceSettings")

Deployment = Literal["real", "simulation"]
DEPLOYMENTS: tuple[Deployment, ...] = ("real", "simulation")


class ConfigError(ValueError):
    """A settings file or override is invalid; the message says where and why."""


class ServiceSettings(BaseModel):
    """Fields every service has. Subclasses add theirs and set ``service``'s literal."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    service: str
    #: Instance name: used in health and liveliness keys (``kinect_top``, ``fusion``...).
    name: str = Field(pattern=r"^[a-z][a-z0-9_\-]{0,63}$")
    #: ``real``: hardware only (a sensor needs a live source, the arm the real backend, the
    #: fusion a calibration file), checked when the settings load and when the service
    #: starts. ``simulation``: anything goes, and a simulated part says so in its health and
    #: liveliness token. A settings *file* must say which (see :func:`load_settings`).
    deployment: Deployment = "simulation"
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    #: SCHED_FIFO priority of every thread of the service, 1 to 49; 0: ordinary scheduling
    #: (:mod:`handover.transport.realtime`). A real cell's files set it; the host must allow
    #: it (the systemd units grant ``LimitRTPRIO=40``), or the service does not start.
    realtime_priority: int = Field(default=0, ge=0, le=MAX_PRIORITY)
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)

    def simulated_parts(self) -> list[str]:
        """The simulated adapters this service would run (empty for real hardware)."""
        return []

    def preflight(self) -> None:
        """Check, before any connection is made, what the service needs to start (files,
        drivers); raise :class:`ValueError` saying what is missing. ``handover run`` calls it
        first, so a misconfigured host fails at once with one line instead of connecting."""


_SERVICES: dict[str, tuple[type[ServiceSettings], Callable[..., Any]]] = {}
_INSTANCES: dict[str, dict[str, Any]] = {}


def register_service(
    kind: str,
    settings_cls: type[ServiceSettings],
    runner: Callable[..., Any],
    instances: Mapping[str, Mapping[str, Any]] | None = None,
) -> None:
    """Make ``kind`` runnable; ``instances`` are named built-in settings (name -> fields)."""
    _SERVICES[kind] = (settings_cls, runner)
    for name, fields in (instances or {}).items():
        _INSTANCES[name] = {"service": kind, "name": name, **fields}


def registered_services() -> dict[str, tuple[type[ServiceSettings], Callable[..., Any]]]:
    return dict(_SERVICES)


def registered_instances() -> dict[str, dict[str, Any]]:
    return {k: dict(v) for k, v in _INSTANCES.items()}


def format_validation_error(exc: ValidationError, source: str) -> str:
    """One line per error, and just one line for one error (what a user most often makes)."""
    items = []
    for err in exc.errors(include_url=False):
        where = ".".join(str(p) for p in err["loc"])
        msg = str(err["msg"]).removeprefix("Value error, ")
        items.append(f"{where}: {msg}" if where else msg)
    if len(items) == 1:
        return f"{source}: invalid settings: {items[0]}"
    return "\n".join(
        [f"{source}: invalid settings ({len(items)} errors)", *(f"  {i}" for i in items)]
    )


def parse_override(item: str) -> tuple[list[str], Any]:
    """``a.b=value`` with ``value`` parsed as a TOML value (bare words are strings)."""
    path, sep, raw = item.partition("=")
    if not sep or not path.strip():
        raise ConfigError(f"--set expects KEY=VALUE (e.g. fusion.method=kalman), got {item!r}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return [p for p in path.strip().split(".") if p], value


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    out = _deep_copy(data)
    for item in overrides:
        path, value = parse_override(item)
        node = out
        for p in path[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set {item!r}: {p!r} is not a table")
            node = nxt
        node[path[-1]] = value
    return out


def _deep_copy(d: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, Mapping) else v for k, v in d.items()}


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such settings file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def load_settings(
    source: str | Path, overrides: Sequence[str] = ()
) -> tuple[ServiceSettings, Callable[..., Any]]:
    """Settings (validated) and the runner of their service, from a file or instance name."""
    src = str(source)
    if src in _INSTANCES and not Path(src).exists():
        data = dict(_INSTANCES[src])
        label = f"built-in settings {src!r}"
    else:
        path = Path(src)
        if not path.suffix and not path.exists():
            valid = ", ".join(sorted(_INSTANCES)) or "(none registered)"
            raise ConfigError(
                f"{src!r} is neither a settings file nor an instance; instances: {valid}"
            )
        data = _read_toml(path)
        label = str(path)
        if "deployment" not in data:
            raise ConfigError(
                f'{label}: say which deployment this is: deployment = "real" (hardware only) '
                f'or deployment = "simulation"'
            )
    data = apply_overrides(data, overrides)
    kind = data.get("service")
    if kind not in _SERVICES:
        valid = ", ".join(sorted(_SERVICES))
        raise ConfigError(f"{label}: 'service' must be one of {valid}; got {kind!r}")
    cls, runner = _SERVICES[kind]
    try:
        return cls.model_validate(data), runner
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, label)) from None


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def dump_toml(data: Mapping[str, Any], _prefix: str = "") -> str:
    """A small TOML writer for settings (scalars, lists, nested tables; None is omitted)."""
    lines: list[str] = []
    tables: list[tuple[str, Mapping[str, Any]]] = []
    for k, v in data.items():
        if v is None:
            continue
        if isinstance(v, Mapping):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines)
    for k, v in tables:
        name = f"{_prefix}{k}"
        body = dump_toml(v, name + ".")
        out += (
            ("\n\n" if out else "")
            + f"[{name}]"
            + ("\n" + body if body and not body.startswith("[") else "\n" + body if body else "")
        )
    return out


def effective_settings_toml(settings: ServiceSettings) -> str:
    """The full effective settings as TOML (what ``handover config NAME`` prints)."""
    return dump_toml(settings.model_dump(mode="json")) + "\n"
