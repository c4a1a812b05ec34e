"""Commands of the benchmarks, calibration and simulation (kept apart to keep cli.py small)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable

__all__ = ["register"]

Add = Callable[..., argparse.ArgumentParser]


def cmd_bench(args: argparse.Namespace) -> int:
    name = args.which
    if name == "codec":
        from handover.bench import codec_bench

        r = codec_bench.main(args.seconds)
    elif name == "hop":
        from handover.bench import hop_bench

        r = hop_bench.main(args.rate or 30.0, args.n or 600)
    elif name == "recorder":
        from handover.bench import recorder_bench

        r = recorder_bench.main(args.n or 100_000, args.rate or 25_000.0)
    else:  # argparse restricts the choices
        raise AssertionError(name)
    if args.json:
        print(json.dumps(r))
    return 0


def register(add: Add) -> None:
    sp = add("bench", cmd_bench, "run a benchmark and print its figures", zenoh=False)
    sp.add_argument("which", choices=("codec", "hop", "recorder"),
                    help="codec: body-frame codec vs JSON; hop: zenoh latency between processes; "
                         "recorder: MCAP recorder throughput")
    sp.add_argument("--seconds", type=float, default=2.0, help="codec: measuring time")
    sp.add_argument("--rate", type=float, default=None, help="hop: Hz (30); recorder: msg/s offered (25000)")
    sp.add_argument("-n", type=int, default=None, help="samples (hop 600, recorder 100000)")
    sp.add_argument("--json", action="store_true", help="also print the figures as JSON")
