"""How much of a run's outcome is its receiver, how much its sensor noise (README, "Two ways
to run"): each seed's receiver, scene and calibration error with its own noise draw (0) and
``--draws - 1`` others (``World(..., noise_draw=k)``), through the lockstep simulation.

    python docs/checks/runs/noise_draws.py --experiment 1 --seeds 0,1,2 --draws 20
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from handover.bench.lockstep import SimSettings, run_handover
from handover.perception.fusion import FusionParams
from handover.sim.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--experiment", type=int, default=1, choices=(1, 2, 3, 4))
    ap.add_argument("--seeds", default="0", help="comma-separated repetition seeds")
    ap.add_argument(
        "--draws", type=int, default=20, help="noise draws per seed, the own one included"
    )
    ap.add_argument("--method", default="weighted")
    a = ap.parse_args()
    sc = load_scenario("default")
    settings = SimSettings(fusion=FusionParams(method=a.method))
    for seed in (int(s) for s in a.seeds.split(",")):
        t = time.monotonic()
        rs = [run_handover(sc, a.experiment, seed, settings, noise_draw=k) for k in range(a.draws)]
        el = [r.error_left_m for r in rs if r.error_left_m is not None]
        er = [r.error_right_m for r in rs if r.error_right_m is not None]
        print(
            f"exp {a.experiment} {a.method} seed {seed}: {sum(r.success for r in rs)} of "
            f"{a.draws} draws delivered (own draw: {rs[0].reason}, {rs[0].detail}); median "
            f"gripper error {np.median(el) * 100:.1f} / {np.median(er) * 100:.1f} cm; reasons "
            f"{', '.join(sorted({r.reason for r in rs}))} ({time.monotonic() - t:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
