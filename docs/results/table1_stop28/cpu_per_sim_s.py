"""CPU seconds per simulated second over 12 handovers (weighted, kalman, average × Exp-1-4, the
third seed), for a paired timing of two code versions on the same machine in the same minutes.

    .venv/bin/python docs/results/table1_stop28/cpu_per_sim_s.py
    PYTHONPATH=/tmp/oldsite .venv/bin/python docs/results/table1_stop28/cpu_per_sim_s.py

(the second form: /tmp/oldsite/sitecustomize.py drops the editable install's finder and puts
an older tree's src first.) Stop 28, old (4071d31) / new, twice each, alternating: 0.1882 /
0.1907, 0.2052 / 0.1897.
"""

import time

import handover
from handover.bench.lockstep import SimSettings, run_handover
from handover.bench.runs import seed_for
from handover.perception.fusion import FusionParams
from handover.sim.scenario import load_scenario


def main() -> None:
    sc = load_scenario("default")
    run_handover(sc, 1, seed_for(0, 1, 0), SimSettings())  # warm-up
    c0, sim = time.process_time(), 0.0
    for m in ("weighted", "kalman", "average"):
        for e in (1, 2, 3, 4):
            settings = SimSettings(fusion=FusionParams(method=m))
            sim += run_handover(sc, e, seed_for(0, e, 2), settings).sim_time_s
    cpu = time.process_time() - c0
    print(handover.__file__, round(cpu / sim, 4), "CPU s per sim s")


if __name__ == "__main__":
    main()
