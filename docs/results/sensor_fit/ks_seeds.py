"""Real against simulated, over several simulated sessions: the KS distance of each
distribution ``handover sim fit-sensor --figure`` compares, and what the simulated pair
measures of the wander's correlation between joints (per group, as the real pairs were), with
the default scenario's sensor model; redraws the committed figure from the first seed.

    .venv/bin/python docs/results/sensor_fit/ks_seeds.py [SEEDS] [SECONDS]   # 0,1,2,3 60
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from handover.sim.scenario import load_scenario
from handover.sim.sensor_fit import measure_pair
from handover.tools.fit_sensor import compare_with_simulation, plot_comparison, simulated_tracks

HERE = Path(__file__).resolve().parent


def main() -> None:
    seeds = [int(s) for s in (sys.argv[1] if len(sys.argv) > 1 else "0,1,2,3").split(",")]
    seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 60.0
    real = json.loads((HERE / "real_stats.json").read_text())["quantiles"]
    sc = load_scenario("default")
    per_key: dict[str, list[float]] = {}
    for seed in seeds:
        cmp = compare_with_simulation(real, sc, seed=seed, seconds=seconds, real_is_quantiles=True)
        if seed == seeds[0]:
            plot_comparison(cmp, HERE / "real_vs_sim.png", real_is_quantiles=True)
        tracks = simulated_tracks(sc, seed, seconds)
        a, b = list(tracks.values())[:2]
        rho = measure_pair("sim pair", a, b).joint_correlation
        print(
            f"seed {seed}: "
            + ", ".join(f"{k} {v:.2f}" for k, v in sorted(cmp.ks.items()))
            + f"; pair joint correlation hands {rho['hands']:.2f}, torso {rho['torso']:.2f}",
            flush=True,
        )
        for k, v in cmp.ks.items():
            per_key.setdefault(k, []).append(v)
    for k, v in sorted(per_key.items()):
        print(f"  {k}: mean {np.mean(v):.2f} ({min(v):.2f}-{max(v):.2f})")


if __name__ == "__main__":
    main()
