"""The knocked-sensor cells before and after stop 29's palm rule (a sensor votes on the palm
only while the SDK reports its palm joints measured), paired by (cell, method, experiment,
repetition): the same seeds, knocks and noise draws, so the two differ by that rule alone.

* before: docs/results/drift_blend_hold/ (stop 28's defaults);
* after: docs/results/drift_palm_measured/ (the same sweep, docs/sweeps/drift_shift.toml).

    python docs/results/drift_palm_measured/paired.py   # → paired.txt
"""

from __future__ import annotations

import csv

from handover.bench.table1 import PairedOutcomes

Key = tuple[str, str, str, str]


def load(path: str) -> dict[Key, dict[str, str]]:
    with open(path) as fh:
        return {(r["cell"], r["method"], r["experiment"], r["rep"]): r for r in csv.DictReader(fh)}


def main() -> None:
    before = load("docs/results/drift_blend_hold/runs.csv")
    after = load("docs/results/drift_palm_measured/runs.csv")
    assert before.keys() == after.keys(), "the two sweeps must hold the same runs"
    ok = {k: (before[k]["success"] == "True", after[k]["success"] == "True") for k in before}
    po = PairedOutcomes(
        "before",
        "after",
        0,
        both=sum(a and b for a, b in ok.values()),
        only_a=sum(a and not b for a, b in ok.values()),
        only_b=sum(b and not a for a, b in ok.values()),
        neither=sum(not a and not b for a, b in ok.values()),
    )
    print(
        f"{len(ok)} runs: delivered before {po.both + po.only_a}, after {po.both + po.only_b}; "
        f"only before {po.only_a}, only after {po.only_b} (exact McNemar p = {po.p_value:.2f})"
    )
    changed = [k for k in sorted(before) if before[k]["reason"] != after[k]["reason"]]
    for k in changed:
        print(
            f"  cell {k[0]} {k[1]} Exp-{k[2]} rep {k[3]}: {before[k]['reason']} → {after[k]['reason']}"
        )


if __name__ == "__main__":
    main()
