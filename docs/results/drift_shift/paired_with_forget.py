"""The knocked-sensor cells with the hand offsets shifted across a refinement (stop 28) against
the same cells with them forgotten (stop 27, docs/results/drift_table1_20/), paired by
(cell, method, experiment, repetition): the same seeds, knocks and noise draws.

    python docs/results/drift_shift/paired_with_forget.py   # → paired_with_forget.txt
"""

from __future__ import annotations

import csv
import math
import statistics

OLD = "docs/results/drift_table1_20/runs.csv"  # cells 1, 2: bottom / top knocked, refined
NEW = "docs/results/drift_shift/runs.csv"  # cells 0, 1: the same with offsets shifted


def load(path: str, cells: dict[str, str]) -> dict[tuple[str, str, str, str], dict[str, str]]:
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


def main() -> None:
    old = load(OLD, {"1": "bottom", "2": "top"})
    new = load(NEW, {"0": "bottom", "1": "top"})
    all_b = all_c = 0
    for cell in ("bottom", "top"):
        n_old = n_new = b = c = 0
        worse_old: list[float] = []
        worse_new: list[float] = []
        for key, o in old.items():
            if key[0] != cell:
                continue
            n = new[key]
            so, sn = o["success"] == "True", n["success"] == "True"
            n_old, n_new = n_old + so, n_new + sn
            b, c = b + (sn and not so), c + (so and not sn)
            if o["error_left_m"] and n["error_left_m"]:
                worse_old.append(max(float(o["error_left_m"]), float(o["error_right_m"])))
                worse_new.append(max(float(n["error_left_m"]), float(n["error_right_m"])))
        all_b, all_c = all_b + b, all_c + c
        print(
            f"{cell} knocked, refined: delivered {n_old} of 160 forgetting, {n_new} shifting; "
            f"only shifting {b}, only forgetting {c} (McNemar p = {mcnemar(b, c):.3f}); "
            f"median worse-hand error {100 * statistics.median(worse_old):.2f} → "
            f"{100 * statistics.median(worse_new):.2f} cm ({len(worse_old)} runs with both)"
        )
    print(
        f"both cells: only shifting {all_b}, only forgetting {all_c} "
        f"(McNemar p = {mcnemar(all_b, all_c):.4f})"
    )


if __name__ == "__main__":
    main()
