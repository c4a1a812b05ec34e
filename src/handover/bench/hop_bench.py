"""Zenoh hop latency between two processes on loopback at a fixed rate: as clients through a
router (the default deployment), or as peers linked directly (``zenoh_mode="peer"``).

Both processes read CLOCK_MONOTONIC, which Linux shares across processes, so the one-way
latency is the receive time minus the send time carried in the payload.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from handover.bench.zenoh_modes import (
    ZENOH_MODES,
    check_zenoh_mode,
    process_settings,
    wait_for_peer_links,
)
from handover.tools.procs import ManagedProcess, free_port, wait_for_port
from handover.transport.bus import open_session
from handover.transport.zenoh_config import ZenohSettings

__all__ = ["main", "run"]

_KEY = "handover/bench/hop"


def _child(settings_json: str, n: int, out: Path) -> None:
    s = open_session(ZenohSettings.model_validate_json(settings_json))
    lat: list[int] = []
    done = threading.Event()
    started = threading.Event()

    def on(sample: object) -> None:
        now = time.monotonic_ns()
        started.set()
        (sent,) = struct.unpack_from("<q", sample.payload.to_bytes())  # type: ignore[attr-defined]
        if sent < 0:
            done.set()
            return
        lat.append(now - sent)

    sub = s.declare_subscriber(_KEY, on)
    # said until heard: the publisher may not have subscribed to it yet
    deadline = time.monotonic() + 60
    while not started.wait(0.05) and time.monotonic() < deadline:
        s.put(_KEY + "/ready", b"1")
    done.wait(120)
    sub.undeclare()
    s.close()
    out.write_text(json.dumps(lat[:n]))


def run(
    rate_hz: float = 30.0, n: int = 600, payload_bytes: int = 1100, zenoh_mode: str = "client"
) -> dict[str, float]:
    check_zenoh_mode(zenoh_mode)  # before any process is started
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as td:
        out = Path(td) / "lat.json"
        with ManagedProcess("router", [sys.executable, "-m", "handover", "router", "-l", ep]):
            wait_for_port("127.0.0.1", port)
            with ManagedProcess(
                "sub",
                [
                    sys.executable,
                    "-m",
                    "handover.bench.hop_bench",
                    "child",
                    process_settings(zenoh_mode, ep).model_dump_json(),
                    str(n),
                    str(out),
                ],
            ) as child:
                s = open_session(process_settings(zenoh_mode, ep))
                ready = threading.Event()
                s.declare_subscriber(_KEY + "/ready", lambda _s: ready.set())
                if not ready.wait(20):
                    raise RuntimeError("benchmark subscriber did not start")
                pub = s.declare_publisher(_KEY, express=True)
                if zenoh_mode == "peer":
                    wait_for_peer_links(s, 1)
                time.sleep(0.2)
                pad = b"\0" * max(0, payload_bytes - 8)
                period = 1.0 / rate_hz
                t_next = time.monotonic()
                for _ in range(n):
                    t_next += period
                    while (d := t_next - time.monotonic()) > 0:
                        time.sleep(d)
                    pub.put(struct.pack("<q", time.monotonic_ns()) + pad)
                time.sleep(0.2)
                pub.put(struct.pack("<q", -1))
                child.proc.wait(30)
                s.close()
        lat = np.array(json.loads(out.read_text()), dtype=float) / 1e6
    return {
        "n": float(len(lat)),
        "rate_hz": rate_hz,
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        "max_ms": float(lat.max()),
        "lost": float(n - len(lat)),
    }


def main(rate_hz: float = 30.0, n: int = 600, zenoh_mode: str = "client") -> dict[str, float]:
    r = run(rate_hz, n, zenoh_mode=zenoh_mode)
    path = "client → router → client" if zenoh_mode == "client" else "peer → peer, direct"
    print(
        f"zenoh hop ({path}, separate processes, {r['rate_hz']:.0f} Hz, "
        f"{r['n']:.0f} samples of 1.1 kB): p50 {r['p50_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms  "
        f"max {r['max_ms']:.3f} ms  lost {r['lost']:.0f}"
    )
    return r


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "child":
        _child(sys.argv[2], int(sys.argv[3]), Path(sys.argv[4]))
    else:
        ap = argparse.ArgumentParser(description=__doc__)
        ap.add_argument("--rate", type=float, default=30.0)
        ap.add_argument("-n", type=int, default=600)
        ap.add_argument("--zenoh-mode", choices=ZENOH_MODES, default="client")
        a = ap.parse_args()
        main(a.rate, a.n, a.zenoh_mode)
