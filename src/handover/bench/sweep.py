"""Sweeps: a grid (or a list) of scenario and settings overrides × methods × experiments × reps.

A sweep file (TOML, see ``docs/sweeps.md``) names a base scenario, the methods, the
experiments, the repetitions and the overrides: ``[overrides]`` for every run, ``[grid]`` for
every combination of the listed values, ``[[cells]]`` for explicit cells. A path is dotted into
the scenario TOML (``sensors.1.pitch_deg``, ``sensors.bottom.noise.white_sigma_m``,
``sensors.*.latency_s``, ``box.size_m``) or, after ``settings.``, into the software under test
(:class:`handover.bench.lockstep.SimSettings`: ``settings.fusion.staleness_ms``). Paths and
values are checked when the file loads: every cell's scenario and settings are built then.

Every (experiment, rep) has the seed Table I gives it (:func:`handover.bench.runs.seed_for`),
common to every method and cell. Each run has an identity (:func:`run_key`): a hash of the
effective scenario, the effective settings with the method, the experiment, the seed and the
code version. Finished runs are appended to ``runs.jsonl`` as they finish; a sweep run again
(after Ctrl-C, or changed) runs only the identities that file does not hold yet.

Runs go to local worker processes, or to a Dask cluster (``cluster=ADDRESS``).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import multiprocessing
import os
import signal
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from handover.bench.runs import (
    RunTask,
    SweepError,
    code_version,
    run_key,
    run_task,
    seed_for,
)
from handover.config import ConfigError
from handover.sim.scenario import Scenario, load_scenario

__all__ = [
    "OUTCOME_FIELDS",
    "SETTINGS_PREFIX",
    "RunTask",
    "Sweep",
    "SweepCell",
    "SweepError",
    "SweepResult",
    "SweepSpec",
    "build_sweep",
    "code_version",
    "format_sweep_summary",
    "load_sweep",
    "plan_runs",
    "read_results",
    "run_key",
    "run_sweep",
    "run_task",
    "write_sweep_tables",
]

#: Paths starting with this go into :class:`SimSettings`; all others into the scenario.
SETTINGS_PREFIX = "settings"

#: The columns every row has, in CSV order (the override paths come after ``label``).
ROW_FIELDS = (
    "sweep",
    "cell",
    "label",
    "method",
    "experiment",
    "rep",
    "seed",
    "success",
    "reason",
    "duration_s",
    "sim_time_s",
    "wall_s",
    "error_left_m",
    "error_right_m",
    "detail",
    "code_version",
    "key",
    "worker",
)

#: What identifies a run's outcome; ``wall_s`` and ``worker`` say where and how fast it ran.
OUTCOME_FIELDS = (
    "success",
    "reason",
    "duration_s",
    "sim_time_s",
    "error_left_m",
    "error_right_m",
    "detail",
)


# -- the sweep file -------------------------------------------------------------------------------


class SweepSpec(BaseModel):
    """A sweep file as written (see the module docstring and ``docs/sweeps.md``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(default="sweep", pattern=r"^[A-Za-z0-9_.\-]{1,64}$")
    description: str = ""
    #: Packaged scenario name or TOML file (relative to the sweep file).
    scenario: str = "default"
    methods: tuple[str, ...] = Field(
        default=("top", "bottom", "average", "weighted", "kalman"), min_length=1
    )
    experiments: tuple[int, ...] = Field(default=(1, 2, 3, 4), min_length=1)
    reps: int = Field(default=30, ge=1, le=100_000)
    seed: int = Field(default=0, ge=0, le=2**32 - 1)
    overrides: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, Any] = Field(default_factory=dict)
    cells: tuple[dict[str, Any], ...] = ()


@dataclass(frozen=True)
class SweepCell:
    """One point of the grid: its overrides (path → value) and what it resolved to."""

    index: int
    label: str
    #: Only the paths that vary (grid axes and per-cell values), in the file's order.
    params: tuple[tuple[str, Any], ...]
    scenario: Scenario
    settings: Any  # SimSettings (imported lazily: the lockstep simulation is heavy)


@dataclass(frozen=True)
class Sweep:
    name: str
    source: str
    description: str
    methods: tuple[str, ...]
    experiments: tuple[int, ...]
    reps: int
    seed: int
    cells: tuple[SweepCell, ...]
    #: The varying paths (CSV columns), and the grid axes among them.
    param_paths: tuple[str, ...]
    grid_paths: tuple[str, ...]


def _flatten(table: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Dotted paths from quoted (``"a.b" = 1``) or bare (``a.b = 1``, nested tables) keys;
    a value is never a table (override the leaves)."""
    for k, v in table.items():
        path = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            yield from _flatten(v, path)
        else:
            yield path, v


def _walk(node: Any, parts: Sequence[str], done: str, label: str, path: str) -> Iterator[list[Any]]:
    """Concrete index paths that ``parts`` names in ``node`` (``*`` expands)."""
    if not parts:
        yield []
        return
    head, rest = parts[0], parts[1:]
    here = done or "the top level"
    if isinstance(node, dict):
        if head == "*":
            for k in node:
                for tail in _walk(node[k], rest, f"{done}.{k}".lstrip("."), label, path):
                    yield [k, *tail]
            return
        if head not in node:
            raise SweepError(
                f"{label}: unknown path {path!r}: no {head!r} at {here}; valid keys there: "
                f"{', '.join(sorted(map(str, node)))}"
            )
        for tail in _walk(node[head], rest, f"{done}.{head}".lstrip("."), label, path):
            yield [head, *tail]
        return
    if isinstance(node, list):
        if head == "*":
            idx = list(range(len(node)))
        elif head.isdigit() and int(head) < len(node):
            idx = [int(head)]
        else:
            ids = [e.get("sensor_id") for e in node if isinstance(e, dict)]
            if head in ids:
                idx = [ids.index(head)]
            else:
                named = f", or a sensor id: {', '.join(map(str, ids))}" if any(ids) else ""
                raise SweepError(
                    f"{label}: unknown path {path!r}: {here} is a list of {len(node)}; valid "
                    f"there: 0..{len(node) - 1} or *{named}"
                )
        for i in idx:
            for tail in _walk(node[i], rest, f"{done}.{i}".lstrip("."), label, path):
                yield [i, *tail]
        return
    raise SweepError(f"{label}: unknown path {path!r}: {here} is a value, not a table")


def _set(root: Any, index_path: Sequence[Any], value: Any) -> None:
    node = root
    for k in index_path[:-1]:
        node = node[k]
    node[index_path[-1]] = json.loads(json.dumps(value))  # a private copy of lists/tables


def _split(path: str) -> tuple[str, list[str]]:
    parts = [p for p in path.split(".") if p]
    if parts and parts[0] == SETTINGS_PREFIX:
        return "settings", parts[1:]
    return "scenario", parts


def _check_path(path: str, bases: Mapping[str, Any], label: str) -> None:
    kind, parts = _split(path)
    if not parts:
        raise SweepError(f"{label}: empty path {path!r}")
    if kind == "settings" and parts[:2] == ["fusion", "method"]:
        raise SweepError(f"{label}: {path!r}: the fusion method is the sweep's `methods` list")
    top = bases[kind]
    if kind == "scenario" and parts[0] not in top:
        raise SweepError(
            f"{label}: unknown path {path!r}: no {parts[0]!r} at the top level; valid keys "
            f"there: {', '.join(sorted([*top, SETTINGS_PREFIX]))}"
        )
    list(_walk(top, parts, "settings" if kind == "settings" else "", label, path))


def _apply(
    bases: Mapping[str, Any], overrides: Sequence[tuple[str, Any]], label: str
) -> dict[str, Any]:
    data = {k: json.loads(json.dumps(v)) for k, v in bases.items()}
    for path, value in overrides:
        kind, parts = _split(path)
        for ip in list(_walk(data[kind], parts, "", label, path)):
            _set(data[kind], ip, value)
    return data


def _show(v: Any) -> str:
    return json.dumps(v, separators=(",", ":"))


def build_sweep(
    spec: SweepSpec,
    *,
    label: str = "sweep",
    base_dir: Path | None = None,
    base_scenario: Scenario | None = None,
    base_settings: Any = None,
) -> Sweep:
    """Check every path and build every cell's scenario and settings (errors: one line)."""
    from handover.adapters.scene.sim import SceneMismatch, reconcile_planner_with
    from handover.bench.lockstep import SimSettings
    from handover.perception.fusion import valid_methods

    if base_scenario is None:
        src = spec.scenario
        if base_dir is not None and not Path(src).is_absolute() and (base_dir / src).is_file():
            src = str(base_dir / src)
        try:
            base_scenario = load_scenario(src)
        except ConfigError as exc:
            raise SweepError(f"{label}: {str(exc).splitlines()[0]}") from None
    settings0 = base_settings if base_settings is not None else SimSettings()
    bases = {
        "scenario": base_scenario.model_dump(mode="json"),
        "settings": settings0.model_dump(mode="json"),
    }
    fixed = list(_flatten(spec.overrides))
    grid = list(_flatten(spec.grid))
    for path, values in grid:
        if not isinstance(values, list) or not values:
            raise SweepError(
                f"{label}: grid {path!r} must be a non-empty list of values, got {_show(values)}"
            )
    cell_rows: list[tuple[str, list[tuple[str, Any]]]] = []
    for i, given in enumerate(spec.cells or ({},)):
        c = dict(given)
        name = c.pop("label", "")
        if not isinstance(name, str):
            raise SweepError(f"{label}: cells[{i}].label must be a string")
        cell_rows.append((name, list(_flatten(c))))
    for path, _ in [*fixed, *grid, *(p for _, ps in cell_rows for p in ps)]:
        _check_path(path, bases, label)
    grid_paths = [p for p, _ in grid]
    cell_paths: list[str] = []
    for _, ps in cell_rows:
        for p, _ in ps:
            if p not in cell_paths and p not in grid_paths:
                cell_paths.append(p)
    param_paths = (*cell_paths, *grid_paths)
    cells: list[SweepCell] = []
    for (name, per_cell), point in itertools.product(
        cell_rows, itertools.product(*(v for _, v in grid))
    ):
        params = [*per_cell, *zip(grid_paths, point, strict=True)]
        index = len(cells)
        desc = ", ".join(f"{p}={_show(v)}" for p, v in params) or "no overrides"
        where = f"{label}: cell {index} ({desc})"
        data = _apply(bases, [*fixed, *params], where)
        try:
            sc = Scenario.model_validate(data["scenario"])
            st = SimSettings.model_validate(data["settings"])
        except ValidationError as exc:
            first = exc.errors(include_url=False)[0]
            loc = ".".join(str(x) for x in first["loc"]) or "<root>"
            raise SweepError(f"{where}: {loc}: {first['msg']}") from None
        try:
            reconcile_planner_with(st.planner, sc)  # the runs would refuse it one by one
        except SceneMismatch as exc:
            raise SweepError(f"{where}: {exc}") from None
        for e in spec.experiments:
            try:
                sc.experiment(e)
            except ValueError as exc:
                raise SweepError(f"{where}: {exc}") from None
        for m in spec.methods:
            if m not in valid_methods(sc.sensor_ids):
                raise SweepError(
                    f"{where}: method {m!r} is unknown for scenario {sc.name!r}; valid: "
                    f"{', '.join(valid_methods(sc.sensor_ids))}"
                )
        lab = " ".join(x for x in (name, ", ".join(f"{p}={_show(v)}" for p, v in params)) if x)
        cells.append(SweepCell(index, lab or "base", tuple(params), sc, st))
    return Sweep(
        name=spec.name,
        source=label,
        description=spec.description,
        methods=spec.methods,
        experiments=spec.experiments,
        reps=spec.reps,
        seed=spec.seed,
        cells=tuple(cells),
        param_paths=param_paths,
        grid_paths=tuple(grid_paths),
    )


def load_sweep(path: str | Path) -> Sweep:
    p = Path(path)
    if not p.is_file():
        raise SweepError(f"{p}: no such sweep file")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{p}: not valid TOML: {exc}") from None
    data.setdefault("name", p.stem)
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        loc = ".".join(str(x) for x in first["loc"]) or "<root>"
        valid = ", ".join(SweepSpec.model_fields)
        hint = f" (the keys of a sweep file: {valid})" if first["type"] == "extra_forbidden" else ""
        raise SweepError(f"{p}: {loc}: {first['msg']}{hint}") from None
    return build_sweep(spec, label=str(p), base_dir=p.parent)


def plan_runs(sweep: Sweep, code: str | None = None) -> list[RunTask]:
    code = code or code_version()
    tasks: list[RunTask] = []
    for c in sweep.cells:
        sc = c.scenario.model_dump(mode="json")
        per_method = {
            m: c.settings.model_copy(
                update={"fusion": c.settings.fusion.model_copy(update={"method": m})}
            ).model_dump(mode="json")
            for m in sweep.methods
        }
        for e in sweep.experiments:
            for rep in range(sweep.reps):
                seed = seed_for(sweep.seed, e, rep)
                for m in sweep.methods:
                    st = per_method[m]
                    key = run_key(sc, st, e, seed, code)
                    tasks.append(RunTask(key, c.index, m, e, rep, seed, sc, st))
    return tasks


# -- the results file -----------------------------------------------------------------------------


def read_results(path: Path) -> dict[str, dict[str, Any]]:
    """Finished runs by key; a torn last line (a kill mid-write) is ignored, later rows win."""
    out: dict[str, dict[str, Any]] = {}
    if not path.is_file():
        return out
    with path.open("rb") as f:
        for line in f:
            try:
                row = json.loads(line)
            except (json.JSONDecodeError, UnicodeDecodeError):
                continue
            if isinstance(row, dict) and isinstance(row.get("key"), str):
                out[row["key"]] = row
    return out


class _Store:
    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._f = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            # A torn last line (killed mid-write) must not glue onto the next row.
            if path.is_file() and path.stat().st_size:
                with path.open("rb+") as f:
                    f.seek(-1, os.SEEK_END)
                    if f.read(1) != b"\n":
                        f.write(b"\n")
            self._f = path.open("a", encoding="utf-8")

    def append(self, row: Mapping[str, Any]) -> None:
        if self._f is not None:
            self._f.write(json.dumps(row, separators=(",", ":")) + "\n")
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


# -- executing ------------------------------------------------------------------------------------


def _ignore_sigint() -> None:
    # Ctrl-C goes to the whole process group: the parent alone handles it (and ends workers).
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_local(tasks: Sequence[RunTask], jobs: int) -> Iterator[dict[str, Any]]:
    if jobs <= 1 or len(tasks) <= 1:
        for t in tasks:
            yield run_task(t)
        return
    pool = multiprocessing.get_context("fork").Pool(
        min(jobs, len(tasks)), initializer=_ignore_sigint
    )
    try:
        yield from pool.imap_unordered(run_task, tasks, chunksize=1)
        pool.close()
    finally:
        pool.terminate()
        pool.join()


def _run_cluster(tasks: Sequence[RunTask], address: str, code: str) -> Iterator[dict[str, Any]]:
    from handover.bench.cluster import run_on_dask

    yield from run_on_dask(tasks, address, code)


Progress = Callable[[int, int, float, int], None]


@dataclass
class SweepResult:
    sweep: Sweep
    tasks: list[RunTask]
    #: Outcome rows by run key (every task's key is here unless interrupted).
    outcomes: dict[str, dict[str, Any]]
    ran: int
    reused: int
    wall_s: float
    jobs: int
    where: str
    results_path: Path | None = None

    def rows(self) -> list[dict[str, Any]]:
        """One tidy row per run of this sweep, in plan order."""
        out = []
        for t in self.tasks:
            o = self.outcomes.get(t.key)
            if o is None:
                continue
            cell = self.sweep.cells[t.cell]
            row: dict[str, Any] = {
                "sweep": self.sweep.name,
                "cell": t.cell,
                "label": cell.label,
            }
            params = dict(cell.params)
            for p in self.sweep.param_paths:
                row[p] = params.get(p)
            row |= {
                "method": t.method,
                "experiment": t.experiment,
                "rep": t.rep,
                "seed": t.seed,
            }
            for k in OUTCOME_FIELDS:
                row[k] = o.get(k)
            row |= {
                "wall_s": o.get("wall_s"),
                "code_version": o.get("code_version"),
                "key": t.key,
                "worker": o.get("worker"),
            }
            out.append(row)
        return out

    @property
    def sim_s(self) -> float:
        return sum(float(r["sim_time_s"] or 0.0) for r in self.rows())


def run_sweep(
    sweep: Sweep,
    *,
    results: Path | None = None,
    jobs: int | None = None,
    cluster: str | None = None,
    fresh: bool = False,
    progress: Progress | None = None,
) -> SweepResult:
    """Run what ``results`` does not hold yet; KeyboardInterrupt leaves the finished runs there."""
    code = code_version()
    tasks = plan_runs(sweep, code)
    from handover.sim.fast_arm import check_arm_step

    for step in sorted({str(t.settings.get("arm_step", "auto")) for t in tasks}):
        # here, in the parent: a fallback to the Python step is said once, not per worker
        check_arm_step(step)  # type: ignore[arg-type]
    done = {} if (fresh or results is None) else read_results(results)
    outcomes = {t.key: done[t.key] for t in tasks if t.key in done}
    todo: list[RunTask] = []
    seen: set[str] = set(outcomes)
    for t in tasks:
        if t.key not in seen:
            seen.add(t.key)
            todo.append(t)
    reused = len({t.key for t in tasks}) - len(todo)
    jobs = jobs or min(os.cpu_count() or 1, 8)
    where = f"cluster {cluster}" if cluster else f"{jobs} local worker(s)"
    store = _Store(results)
    t0 = time.monotonic()
    ran = 0
    if progress:
        progress(0, len(todo), 0.0, reused)
    try:
        runs = _run_cluster(todo, cluster, code) if cluster else _run_local(todo, jobs)
        for row in runs:
            if row["code_version"] != code:
                raise SweepError(
                    f"worker {row['worker']} runs handover code {row['code_version']}, this "
                    f"machine {code}: install the same build everywhere"
                )
            store.append(row)
            outcomes[row["key"]] = row
            ran += 1
            if progress:
                progress(ran, len(todo), time.monotonic() - t0, reused)
    finally:
        store.close()
    return SweepResult(
        sweep, tasks, outcomes, ran, reused, time.monotonic() - t0, jobs, where, results
    )


def progress_bar(done: int, total: int, elapsed_s: float, reused: int = 0) -> None:
    """A bar with the ETA on a terminal; a line per ~10 % otherwise (batch logs)."""
    if total == 0:
        if reused:
            sys.stderr.write(f"all {reused} runs already done\n")
        return
    eta = elapsed_s / done * (total - done) if done else math.nan
    eta_txt = "?" if math.isnan(eta) else f"{eta:4.0f} s"
    note = f"  ({reused} reused)" if reused else ""
    if sys.stderr.isatty():
        width = 30
        k = int(width * done / total)
        sys.stderr.write(
            f"\r[{'#' * k}{'.' * (width - k)}] {done}/{total}  {elapsed_s:5.0f} s  "
            f"eta {eta_txt}{note} "
        )
        if done == total:
            sys.stderr.write("\n")
    elif done in (0, total) or done * 10 // total != (done - 1) * 10 // total:
        sys.stderr.write(f"{done}/{total} runs  {elapsed_s:.0f} s  eta {eta_txt}{note}\n")
    sys.stderr.flush()


# -- outputs --------------------------------------------------------------------------------------


def _csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, list | dict | tuple):
        return _show(v)
    return v


def summarize(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Success per (cell, method, experiment), with the Wilson 95 % interval."""
    groups: dict[tuple[int, str, int], list[Mapping[str, Any]]] = {}
    labels: dict[int, str] = {}
    for r in rows:
        groups.setdefault((r["cell"], r["method"], r["experiment"]), []).append(r)
        labels[r["cell"]] = r["label"]
    out = []
    for (cell, m, e), rs in groups.items():
        n = len(rs)
        k = sum(bool(r["success"]) for r in rs)
        lo, hi = wilson(k, n)
        d = sorted(r["duration_s"] for r in rs if r["success"] and r["duration_s"] is not None)
        out.append(
            {
                "cell": cell,
                "label": labels[cell],
                "method": m,
                "experiment": e,
                "n": n,
                "successes": k,
                "success_rate": round(k / n, 4),
                "ci95": [round(lo, 4), round(hi, 4)],
                "duration_median_s": None if not d else round(d[len(d) // 2], 3),
            }
        )
    return out


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # at k = 0 and k = n the bound is exactly 0 and 1; the formula misses it by a rounding
    # (n = 10: 0.9999999999999999), which made the plots' error bars negative
    lo = 0.0 if k == 0 else max(0.0, mid - half)
    hi = 1.0 if k == n else min(1.0, mid + half)
    return lo, hi


def write_sweep_tables(res: SweepResult, out: Path) -> list[Path]:
    """``runs.csv`` and ``runs.json``: one row per run, every parameter and the outcome."""
    out.mkdir(parents=True, exist_ok=True)
    rows = res.rows()
    cols = [*ROW_FIELDS[:3], *res.sweep.param_paths, *ROW_FIELDS[3:]]
    p_csv = out / "runs.csv"
    with p_csv.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: _csv_value(r.get(k)) for k in cols})
    s = res.sweep
    doc = {
        "sweep": s.name,
        "source": s.source,
        "description": s.description,
        "methods": list(s.methods),
        "experiments": list(s.experiments),
        "reps": s.reps,
        "seed": s.seed,
        "parameters": list(s.param_paths),
        "grid": list(s.grid_paths),
        "cells": [{"cell": c.index, "label": c.label, "params": dict(c.params)} for c in s.cells],
        "code_version": code_version(),
        "runs": len(rows),
        "ran_now": res.ran,
        "reused": res.reused,
        "wall_time_s": round(res.wall_s, 2),
        "worker_time_s": round(sum(float(r["wall_s"] or 0) for r in rows), 2),
        "simulated_time_s": round(res.sim_s, 1),
        "where": res.where,
        "summary": summarize(rows),
        "rows": rows,
    }
    p_json = out / "runs.json"
    p_json.write_text(json.dumps(doc, indent=1))
    return [p_csv, p_json]


def format_sweep_summary(res: SweepResult) -> str:
    s = res.sweep
    summ = {(r["cell"], r["method"], r["experiment"]): r for r in summarize(res.rows())}
    lines = [
        f"sweep {s.name!r}: {len(s.cells)} cell(s) × {len(s.methods)} method(s) × "
        f"{len(s.experiments)} experiment(s) × {s.reps} rep(s) (seed {s.seed}); success %",
    ]
    for c in s.cells:
        lines.append("")
        lines.append(f"cell {c.index}: {c.label}")
        lines.append(f"  {'method':10}" + "".join(f"{'Exp-' + str(e):>10}" for e in s.experiments))
        for m in s.methods:
            row = f"  {m:10}"
            for e in s.experiments:
                x = summ.get((c.index, m, e))
                row += f"{'-':>10}" if x is None else f"{100 * x['success_rate']:10.1f}"
            lines.append(row)
    rows = res.rows()
    lines.append("")
    lines.append(
        f"{len(rows)} runs ({res.ran} run now on {res.where}, {res.reused} reused) in "
        f"{res.wall_s:.1f} s wall; {res.sim_s:.0f} s simulated"
    )
    return "\n".join(lines)
