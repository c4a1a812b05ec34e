"""Recorder throughput: a publisher process floods, ``handover record`` writes; count the file."""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from handover.logs.mcap_io import ReadReport, iter_log
from handover.tools.procs import ManagedProcess, free_port, wait_for_port

__all__ = ["main", "run"]

_FLOOD = """
import sys, time, zenoh, json
from handover.transport.bus import open_session
from handover.transport.zenoh_config import ZenohSettings
from handover import codec
from handover.bench.codec_bench import make_body_frame
ep, n, rate = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
s = open_session(ZenohSettings(connect=(ep,)))
pub = s.declare_publisher("handover/sensors/top/body",
                          congestion_control=zenoh.CongestionControl.BLOCK)
payload = codec.encode(make_body_frame())
time.sleep(1.0)
t0 = time.monotonic()
period = 1.0 / rate if rate > 0 else 0.0
for i in range(n):
    if period:
        due = t0 + i * period
        while time.monotonic() < due:
            pass
    pub.put(payload)
dt = time.monotonic() - t0
print(json.dumps({"sent": n, "seconds": dt}))
time.sleep(0.5)
s.close()
"""


def run(n: int = 100_000, rate: float = 25_000.0) -> dict[str, float]:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as td:
        out = Path(td) / "rec.mcap"
        flood_log = Path(td) / "flood.log"
        with ManagedProcess("router", [sys.executable, "-m", "handover", "router", "-l", ep]):
            wait_for_port("127.0.0.1", port)
            rec = ManagedProcess(
                "record",
                [
                    sys.executable,
                    "-m",
                    "handover",
                    "record",
                    "-e",
                    ep,
                    "-o",
                    str(out),
                    "handover/**",
                ],
                log_path=Path(td) / "rec.log",
            )
            time.sleep(1.5)
            flood = ManagedProcess(
                "flood", [sys.executable, "-c", _FLOOD, ep, str(n), str(rate)], log_path=flood_log
            )
            flood.proc.wait(300)
            time.sleep(1.0)
            rec.stop()
            sent = json.loads(flood_log.read_text().strip().splitlines()[-1])
        report = ReadReport()
        times = [r.log_ns for r in iter_log(out, report=report)]
    got = len(times)
    span = (times[-1] - times[0]) / 1e9 if got > 1 else float("nan")
    return {
        "sent": float(sent["sent"]),
        "written": float(got),
        "lost": float(sent["sent"] - got),
        "publish_rate_msg_s": sent["sent"] / sent["seconds"],
        "recorded_rate_msg_s": got / span if span else float("nan"),
        "file_complete": float(report.complete),
    }


def main(n: int = 100_000, rate: float = 25_000.0) -> dict[str, float]:
    r = run(n, rate)
    print(
        f"recorder: {r['sent']:.0f} BodyFrames (1.1 kB) offered at "
        f"{r['publish_rate_msg_s']:.0f} msg/s, "
        f"written {r['written']:.0f} at {r['recorded_rate_msg_s']:.0f} msg/s, lost {r['lost']:.0f} "
        "(target ≥ 20,000 msg/s, zero loss)"
    )
    return r
