"""The paper's Table I: success rate and duration per method × experiment, from the lockstep sim.

Every (experiment, repetition) has one seed, shared by all methods: each method meets the same
receivers, sensor noise and timing (common random numbers: the sensor model takes the same draws
every frame whatever the arms hide, since stop 27), so differences between methods come from the
methods, and :func:`paired_outcomes` compares two methods run by run. The simulation never
learns which method it is running.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from handover.bench.lockstep import HandoverResult, SimSettings
from handover.bench.runs import seed_for
from handover.bench.sweep import (
    Progress,
    SweepResult,
    SweepSpec,
    build_sweep,
    progress_bar,
    run_sweep,
    write_sweep_tables,
)
from handover.sim.scenario import Scenario, load_scenario

__all__ = [
    "PAIRED_REPORT",
    "PAPER_TABLE1",
    "PairedOutcomes",
    "Table1",
    "format_table1",
    "paired_outcomes",
    "progress_bar",
    "run_table1",
    "seed_for",
]

#: Table I of the paper: success % and duration (mean, ±95 % CI) per method and experiment.
PAPER_TABLE1: dict[str, dict[int, tuple[float, tuple[float, float] | None]]] = {
    "top": {
        1: (96.7, (3.02, 0.33)),
        2: (16.7, (3.77, 2.50)),
        3: (90.0, (3.69, 0.28)),
        4: (0.0, None),
    },
    "bottom": {
        1: (26.7, (7.20, 0.46)),
        2: (93.3, (4.09, 1.39)),
        3: (0.0, None),
        4: (90.0, (3.84, 0.90)),
    },
    "average": {
        1: (60.0, (4.32, 0.65)),
        2: (40.0, (5.39, 0.8)),
        3: (6.7, (9.55, 2.3)),
        4: (0.0, None),
    },
    "weighted": {
        1: (96.7, (3.18, 0.43)),
        2: (90.0, (3.53, 0.99)),
        3: (96.7, (3.88, 0.42)),
        4: (86.7, (3.05, 0.63)),
    },
}


@dataclass
class Cell:
    method: str
    experiment: int
    results: list[HandoverResult]

    @property
    def n(self) -> int:
        return len(self.results)

    @property
    def success_rate(self) -> float:
        return sum(r.success for r in self.results) / max(self.n, 1)

    def durations(self) -> list[float]:
        return [r.duration_s for r in self.results if r.success and r.duration_s is not None]

    def duration_stats(self) -> tuple[float | None, float | None]:
        d = self.durations()
        if not d:
            return None, None
        mean = float(np.mean(d))
        if len(d) < 2:
            return mean, None
        half = float(stats.t.ppf(0.975, len(d) - 1) * np.std(d, ddof=1) / math.sqrt(len(d)))
        return mean, half

    def failures(self) -> dict[str, int]:
        return dict(Counter(r.reason for r in self.results if not r.success))


@dataclass
class Table1:
    scenario: Scenario
    reps: int
    base_seed: int
    cells: dict[tuple[str, int], Cell]
    wall_s: float
    sim_s: float
    jobs: int
    sweep: SweepResult | None = None

    def as_json(self) -> dict[str, Any]:
        results: dict[str, dict[str, Any]] = {}
        for (m, e), c in sorted(self.cells.items()):
            mean, ci = c.duration_stats()
            results.setdefault(m, {})[str(e)] = {
                "success_rate": round(c.success_rate, 4),
                "n": c.n,
                "duration_mean_s": None if mean is None else round(mean, 3),
                "duration_ci95_s": None if ci is None else round(ci, 3),
                "failures": c.failures(),
            }
        return {
            "scenario": self.scenario.model_dump(mode="json"),
            "reps": self.reps,
            "seed": self.base_seed,
            "jobs": self.jobs,
            "wall_time_s": round(self.wall_s, 2),
            "simulated_time_s": round(self.sim_s, 1),
            "sim_to_wall": round(self.sim_s / self.wall_s, 2) if self.wall_s else None,
            "ran_now": None if self.sweep is None else self.sweep.ran,
            "reused": None if self.sweep is None else self.sweep.reused,
            "results": results,
            "paired": [
                {
                    "methods": [po.method_a, po.method_b],
                    "experiment": po.experiment,
                    "both": po.both,
                    "only_first": po.only_a,
                    "only_second": po.only_b,
                    "neither": po.neither,
                    "p_value": round(po.p_value, 4),
                }
                for a, b in PAIRED_REPORT
                for e in sorted({e for _, e in self.cells})
                if (a, e) in self.cells and (b, e) in self.cells
                for po in (paired_outcomes(self, a, b, e),)
            ],
        }


@dataclass(frozen=True)
class PairedOutcomes:
    """Two methods on the same seeds of one experiment: how often each delivered where the
    other did not, and the exact (binomial) McNemar p-value of that split."""

    method_a: str
    method_b: str
    experiment: int
    both: int
    only_a: int
    only_b: int
    neither: int

    @property
    def p_value(self) -> float:
        n = self.only_a + self.only_b
        return 1.0 if n == 0 else float(stats.binomtest(self.only_a, n, 0.5).pvalue)


def paired_outcomes(t: Table1, method_a: str, method_b: str, experiment: int) -> PairedOutcomes:
    """Run-by-run comparison of two methods' cells (paired by seed); raises KeyError naming the
    cells the table has when one is missing."""
    try:
        ca, cb = t.cells[(method_a, experiment)], t.cells[(method_b, experiment)]
    except KeyError:
        raise KeyError(
            f"no cell ({method_a!r} or {method_b!r}, Exp-{experiment}); the table has "
            f"{sorted(t.cells)}"
        ) from None
    a = {r.seed: r.success for r in ca.results}
    b = {r.seed: r.success for r in cb.results}
    seeds = sorted(a.keys() & b.keys())
    return PairedOutcomes(
        method_a,
        method_b,
        experiment,
        both=sum(a[s] and b[s] for s in seeds),
        only_a=sum(a[s] and not b[s] for s in seeds),
        only_b=sum(b[s] and not a[s] for s in seeds),
        neither=sum(not a[s] and not b[s] for s in seeds),
    )


#: The comparisons the report prints when both methods are in the table: ours and the plain
#: average, each against the paper's weighted fusion.
PAIRED_REPORT = (("kalman", "weighted"), ("average", "weighted"))


def run_table1(
    scenario: Scenario | str | Path = "default",
    *,
    methods: Sequence[str] = ("top", "bottom", "average", "weighted", "kalman"),
    experiments: Sequence[int] = (1, 2, 3, 4),
    reps: int = 30,
    seed: int = 0,
    jobs: int | None = None,
    settings: SimSettings | None = None,
    progress: Progress | None = None,
    results: Path | None = None,
    cluster: str | None = None,
    fresh: bool = False,
) -> Table1:
    """Table I as one sweep: one cell (the scenario as it is), every method × experiment × rep.

    ``results`` (a ``runs.jsonl``) keeps finished runs: run again, only the missing ones run.
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    spec = SweepSpec(
        name="table1",
        scenario=sc.name,
        methods=tuple(methods),
        experiments=tuple(experiments),
        reps=reps,
        seed=seed,
    )
    sweep = build_sweep(spec, label="table1", base_scenario=sc, base_settings=settings)
    res = run_sweep(
        sweep, results=results, jobs=jobs, cluster=cluster, fresh=fresh, progress=progress
    )
    cells = {(m, e): Cell(m, e, []) for m in methods for e in experiments}
    for row in res.rows():
        cells[(row["method"], row["experiment"])].results.append(
            HandoverResult(
                row["experiment"],
                row["seed"],
                row["success"],
                row["reason"],
                row["duration_s"],
                row["sim_time_s"],
                row["error_left_m"],
                row["error_right_m"],
                row["detail"],
            )
        )
    for c in cells.values():
        c.results.sort(key=lambda r: r.seed)
    return Table1(sc, reps, seed, cells, res.wall_s, res.sim_s, res.jobs, res)


def format_table1(t: Table1) -> str:
    methods = sorted({m for m, _ in t.cells}, key=lambda m: (m not in PAPER_TABLE1, m))
    exps = sorted({e for _, e in t.cells})
    lines = [
        f"Table I ({t.reps} repetitions per cell, scenario {t.scenario.name!r}, "
        f"seed {t.base_seed}); "
        "paper's value in brackets",
        "",
    ]
    head = f"{'method':10}" + "".join(f"{'Exp-' + str(e) + ' success %':>22}" for e in exps)
    lines.append(head)
    for m in methods:
        row = f"{m:10}"
        for e in exps:
            c = t.cells[(m, e)]
            paper = PAPER_TABLE1.get(m, {}).get(e)
            pp = f"[{paper[0]:5.1f}]" if paper else "       "
            row += f"{100 * c.success_rate:14.1f} {pp}"
        lines.append(row)
    lines.append("")
    lines.append(f"{'method':10}" + "".join(f"{'Exp-' + str(e) + ' duration s':>24}" for e in exps))
    for m in methods:
        row = f"{m:10}"
        for e in exps:
            mean, ci = t.cells[(m, e)].duration_stats()
            ours = (
                "no data"
                if mean is None
                else (f"{mean:.2f} ± {ci:.2f}" if ci is not None else f"{mean:.2f}")
            )
            paper = PAPER_TABLE1.get(m, {}).get(e)
            pd = (
                ""
                if not paper
                else ("[no data]" if paper[1] is None else f"[{paper[1][0]:.2f}±{paper[1][1]:.2f}]")
            )
            row += f"{ours:>13} {pd:>10}"
        lines.append(row)
    lines.append("")
    lines.append("failures by reason:")
    for m in methods:
        parts = []
        for e in exps:
            f = t.cells[(m, e)].failures()
            if f:
                parts.append(f"Exp-{e}: " + ", ".join(f"{k} {v}" for k, v in sorted(f.items())))
        lines.append(f"  {m:10} " + ("; ".join(parts) or "none"))
    lines.append("")
    pairs = [(a, b) for a, b in PAIRED_REPORT if a in methods and b in methods]
    if pairs:
        lines.append(
            "paired by seed (same receivers and sensor noise): both delivered / only the first "
            "/ only the second / neither, exact McNemar p"
        )
        for a, b in pairs:
            parts = []
            for e in exps:
                po = paired_outcomes(t, a, b, e)
                parts.append(
                    f"Exp-{e} {po.both}/{po.only_a}/{po.only_b}/{po.neither} p={po.p_value:.2f}"
                )
            lines.append(f"  {a} vs {b}: " + "; ".join(parts))
        lines.append("")
    reused = t.sweep.reused if t.sweep is not None else 0
    where = t.sweep.where if t.sweep is not None else f"{t.jobs} worker(s)"
    if reused and t.sweep is not None:
        lines.append(
            f"{len(t.cells) * t.reps} handovers: {reused} reused from "
            f"{t.sweep.results_path}, {t.sweep.ran} run now in {t.wall_s:.1f} s wall on {where}"
        )
    else:
        where = where.replace("local worker(s)", "worker(s)")
        lines.append(
            f"{len(t.cells) * t.reps} handovers in {t.wall_s:.1f} s wall on {where}; "
            f"{t.sim_s:.0f} s simulated ({t.sim_s / max(t.wall_s, 1e-9):.1f}× real time)"
        )
    return "\n".join(lines)


def write_outputs(t: Table1, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    p = out / "table1.json"
    p.write_text(json.dumps(t.as_json(), indent=2))
    written = [p]
    if t.sweep is not None:
        written += write_sweep_tables(t.sweep, out)
    return written
