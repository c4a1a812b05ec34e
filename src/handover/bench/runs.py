"""One run of a sweep: its identity, its task (plain data for any worker) and its execution.

Shared by :mod:`handover.bench.sweep` (local workers) and :mod:`handover.bench.cluster`
(Dask workers), so a worker imports only this and the simulation.
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import socket
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from handover.config import ConfigError
from handover.sim.scenario import Scenario

__all__ = [
    "RunTask",
    "SweepError",
    "code_version",
    "run_key",
    "run_task",
    "seed_for",
    "simulation_sources",
    "source_version",
    "worker_name",
]


def seed_for(base_seed: int, experiment: int, rep: int) -> int:
    """One seed per (experiment, repetition), independent of the method (Table I's)."""
    return int(np.random.SeedSequence([base_seed, experiment, rep]).generate_state(1)[0])


class SweepError(ConfigError):
    """A sweep file or a sweep run is invalid; the message is one line naming what and why."""


# -- run identity ---------------------------------------------------------------------------------


def _package_root() -> Path:
    import handover

    return Path(handover.__file__).parent


def simulation_sources(root: Path) -> list[Path]:
    """The files of the package at ``root`` that the lockstep simulation runs: every module
    ``bench/lockstep.py`` imports, directly or not (module-level or inside functions), and
    the C/C++ sources beside them. Only files under ``root`` are read; third-party packages
    enter :func:`source_version` by their versions instead."""
    pkg = root.name
    seen: set[Path] = set()
    todo = [root / "bench" / "lockstep.py"]

    def module_file(dotted: str) -> Path | None:
        parts = dotted.split(".")
        if parts[0] != pkg:
            return None
        base = root.joinpath(*parts[1:])
        for f in (base.with_suffix(".py"), base / "__init__.py"):
            if f.is_file():
                return f
        return None

    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        rel = f.relative_to(root).with_suffix("")
        here = [pkg, *rel.parts] if rel.name != "__init__" else [pkg, *rel.parts[:-1]]
        package = here if f.name == "__init__.py" else here[:-1]
        for i in range(1, len(here)):  # importing a.b.c runs a/__init__ and a/b/__init__
            init = module_file(".".join(here[:i]))
            if init is not None:
                todo.append(init)
        for node in ast.walk(ast.parse(f.read_bytes(), str(f))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    anchor = package[: len(package) - node.level + 1]
                    mod = ".".join([*anchor, *([node.module] if node.module else [])])
                else:
                    mod = node.module or ""
                names = [mod, *(f"{mod}.{a.name}" for a in node.names)]
            for name in names:
                g = module_file(name)
                if g is not None:
                    todo.append(g)
    files = sorted(seen)
    dirs = {f.parent for f in files}
    files += sorted(
        f for d in dirs for f in d.iterdir() if f.suffix in (".c", ".cc", ".cpp", ".h", ".hpp")
    )
    return files


@cache
def code_version() -> str:
    """A hash of the simulation's code: the source of every handover module the lockstep
    simulation imports (:func:`simulation_sources`), C/C++ sources beside them, and the
    versions of the numerical libraries. A change anywhere in it gives every run a new
    identity."""
    return source_version(_package_root())


def source_version(root: Path) -> str:
    """:func:`code_version` of the package at ``root``."""
    files = simulation_sources(root)
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    for dist in ("numpy", "scipy", "pin", "numba"):
        try:
            h.update(f"{dist}=={metadata.version(dist)}\0".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{dist} absent\0".encode())
    return h.hexdigest()[:16]


def run_key(scenario: Mapping[str, Any], settings: Mapping[str, Any], experiment: int, seed: int,
            code: str) -> str:  # fmt: skip
    """The identity of one run: everything that decides its outcome."""
    doc = {
        "scenario": scenario,
        "settings": settings,
        "experiment": experiment,
        "seed": seed,
        "code": code,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:24]


@dataclass(frozen=True)
class RunTask:
    """One handover to run; plain data, so it pickles to any worker."""

    key: str
    cell: int
    method: str
    experiment: int
    rep: int
    seed: int
    scenario: dict[str, Any] = field(repr=False)
    settings: dict[str, Any] = field(repr=False)


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_task(task: RunTask) -> dict[str, Any]:
    """Run one handover (in whatever process this is) and return its outcome row."""
    from handover.bench.lockstep import SimSettings, run_handover

    sc = Scenario.model_validate(task.scenario)
    st = SimSettings.model_validate(task.settings)
    t0 = time.perf_counter()
    r = run_handover(sc, task.experiment, task.seed, st)
    wall = time.perf_counter() - t0
    return {
        "key": task.key,
        "experiment": task.experiment,
        "seed": task.seed,
        "method": task.method,
        "success": bool(r.success),
        "reason": r.reason,
        "duration_s": r.duration_s,
        "sim_time_s": r.sim_time_s,
        "wall_s": round(wall, 4),
        "error_left_m": r.error_left_m,
        "error_right_m": r.error_right_m,
        "detail": r.detail,
        "code_version": code_version(),
        "worker": worker_name(),
    }
