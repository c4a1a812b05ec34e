"""The knocked-sensor cells at three steps of stop 28, paired by (cell, method, experiment,
repetition): the same seeds, knocks and noise draws, so the steps differ by their code alone.

* forget: stop 27's code, the offsets forgotten at a refinement (docs/results/drift_table1_20/,
  cells 1 and 2);
* shift: the offsets carried across it (docs/results/drift_shift/);
* hold only: also delivery held until the first refinement is blended in
  (docs/results/drift_no_restart/, planner.restart_still_after_hold = false);
* blend hold: and the planner's still hands' average started again when the hold lifts
  (docs/results/drift_blend_hold/; the defaults since stop 28).

    python docs/results/drift_blend_hold/paired.py   # → paired.txt
"""

from __future__ import annotations

import csv
import math
import statistics

Key = tuple[str, str, str, str]
STEPS = {
    "forget": ("docs/results/drift_table1_20/runs.csv", {"1": "bottom", "2": "top"}),
    "shift": ("docs/results/drift_shift/runs.csv", {"0": "bottom", "1": "top"}),
    "hold only": ("docs/results/drift_no_restart/runs.csv", {"0": "bottom", "1": "top"}),
    "blend hold": ("docs/results/drift_blend_hold/runs.csv", {"0": "bottom", "1": "top"}),
}


def load(path: str, cells: dict[str, str]) -> dict[Key, dict[str, str]]:
    with open(path) as fh:
        return {
            (cells[r["cell"]], r["method"], r["experiment"], r["rep"]): r
            for r in csv.DictReader(fh)
            if r["cell"] in cells
        }


def mcnemar(b: int, c: int) -> float:
    """Exact two-sided McNemar p for b and c discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2**n)


def ok(r: dict[str, str]) -> bool:
    return r["success"] == "True"


def main() -> None:
    runs = {name: load(path, cells) for name, (path, cells) in STEPS.items()}
    print("success %, Exp-1 / 2 / 3 / 4, per step")
    for cell in ("bottom", "top"):
        for m in ("weighted", "kalman"):
            cols = []
            for name, rs in runs.items():
                pct = [
                    100 * sum(ok(rs[(cell, m, e, str(k))]) for k in range(20)) / 20 for e in "1234"
                ]
                cols.append(f"{name} {' / '.join(f'{p:.0f}' for p in pct)}")
            print(f"  {cell} knocked, {m}: " + "; ".join(cols))
    pairs = (
        ("forget", "shift"),
        ("shift", "hold only"),
        ("hold only", "blend hold"),
        ("shift", "blend hold"),
        ("forget", "blend hold"),
    )
    for a, b in pairs:
        ra, rb = runs[a], runs[b]
        for scope, keys in (
            ("both cells", list(ra)),
            ("bottom knocked, Exp-2", [k for k in ra if k[0] == "bottom" and k[2] == "2"]),
            ("everything else", [k for k in ra if not (k[0] == "bottom" and k[2] == "2")]),
        ):
            gain = sum(ok(rb[k]) and not ok(ra[k]) for k in keys)
            loss = sum(ok(ra[k]) and not ok(rb[k]) for k in keys)
            print(
                f"{a} → {b}, {scope}: delivered {sum(ok(ra[k]) for k in keys)} → "
                f"{sum(ok(rb[k]) for k in keys)} of {len(keys)}; only {b} {gain}, only {a} "
                f"{loss} (McNemar p = {mcnemar(gain, loss):.3f})"
            )
    for name, rs in runs.items():
        d = [float(r["duration_s"]) for r in rs.values() if ok(r)]
        print(f"{name}: median duration of a delivered run {statistics.median(d):.2f} s")


if __name__ == "__main__":
    main()
