"""Only the robot's own planner may move it: TLS with mutual authentication, and the router's
access control (deploy/zenoh/router.json5), checked against real sessions.

The robot PC runs its router, the fusion and the arm controller; a probe on the robot PC sees
everything that gets through. Attackers on the laptop (and on a sensor PC) try to publish arm
targets, sensor frames and a liveliness token; nothing they send may reach a service. Positive
controls from the hosts that *are* allowed prove that the same messages would have arrived.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

from .cell import Cell, ProbeLog, Staged, run_checked
from .inject import ATTACK_SEQ

pytestmark = [pytest.mark.netns, pytest.mark.slow]

INJECT = str(Path(__file__).with_name("inject.py"))
CONTROL_SEQ = 8_000_000
TLS = "transport/link/tls"


def _attack(cell: Cell, host: str, name: str, tmp: Path, *args: str) -> dict[str, Any]:
    out = tmp / f"{name}.json"
    p = cell.start_tool(
        host,
        name,
        [sys.executable, INJECT, "attack", "--out", str(out), "--open-timeout", "2", *args],
    )
    rc = p.proc.proc.wait(60)
    assert rc == 0, f"{name}: {p.proc.tail(20)}"
    result: dict[str, Any] = json.loads(out.read_text())
    return result


def _targets_from(probe: ProbeLog, lo: int, hi: int) -> list[dict[str, Any]]:
    return [t for t in probe.of("target") if lo <= t["seq"] < hi]


def _frames_from(probe: ProbeLog, seq_lo: int, seq_hi: int) -> list[dict[str, Any]]:
    return [f for f in probe.of("frame") if seq_lo <= f["seq"] < seq_hi]


@pytest.fixture
def rogue(tmp_path: Path) -> Path:
    """A second CA that also issues a certificate named robot-pc (an impostor's PKI)."""
    d = tmp_path / "rogue"
    run_checked(["bash", str(Path(__file__).parents[2] / "deploy/gen-certs.sh"), "-o", str(d)])
    return d


def test_only_authorised_hosts_reach_services(
    cell: Cell, staged: Staged, rogue: Path, tmp_path: Path, figures: dict[str, object]
) -> None:
    cell.start_unit("c", "handover-router.service", name="router")
    cell.wait_ready(["router"], 30.0)
    probe = cell.probe("c", frames=True)
    for inst in ("fusion", "arm_ctrl"):
        cell.start_unit("c", "handover@.service", inst)
    cell.wait_ready(["fusion", "arm_ctrl"], 90.0)
    probe.wait("state", timeout_s=10.0, what="arm state")
    t_attacks = probe.of("state")[-1]["t"]
    laptop_tls = str(staged.root("laptop") / "etc/handover/tls")

    # -- sessions that must not open at all ---------------------------------------------------
    no_cert = _attack(
        cell,
        "l",
        "no-cert",
        tmp_path,
        "--targets",
        "--frames",
        "top",
        "--cfg",
        f"{TLS}/connect_certificate:null",
        "--cfg",
        f"{TLS}/connect_private_key:null",
        "--cfg",
        f"{TLS}/enable_mtls:false",
    )
    plain = _attack(
        cell,
        "l",
        "plain-tcp",
        tmp_path,
        "--targets",
        "--frames",
        "top",
        "-e",
        "tcp/robot-pc:7447",
        "--cfg",
        'transport/link/protocols:["tcp"]',
    )
    forged = _attack(
        cell,
        "l",
        "forged-cert",
        tmp_path,
        "--targets",
        "--frames",
        "top",
        "--cfg",
        f'{TLS}/root_ca_certificate:"{laptop_tls}/ca.pem"',
        "--cfg",
        f'{TLS}/connect_certificate:"{rogue}/robot-pc/host.pem"',
        "--cfg",
        f'{TLS}/connect_private_key:"{rogue}/robot-pc/host.key"',
    )
    for name, r in (("no certificate", no_cert), ("plain TCP", plain), ("forged", forged)):
        assert not r["open"], f"a session with {name} opened: {r}"

    # -- authenticated, but not allowed ------------------------------------------------------
    laptop = _attack(
        cell,
        "l",
        "laptop",
        tmp_path,
        "--targets",
        "--frames",
        "top",
        "bottom",
        "--token",
        "planner",
        "kinect_top",
    )
    assert laptop["open"] and laptop["arm_state_seen"], laptop  # it may watch...
    sensor_a = _attack(
        cell,
        "a",
        "sensor-a-wrong-keys",
        tmp_path,
        "--targets",
        "--frames",
        "bottom",
        "--token",
        "planner",
        "--seq",
        str(ATTACK_SEQ + 1000),
    )
    assert sensor_a["open"], sensor_a
    t_after = probe.wait("state", after_ns=probe.of("state")[-1]["t"] + 1, timeout_s=5.0)["t"]

    # ...and nothing it sent reached anyone on the robot PC
    leaked_targets = _targets_from(probe, ATTACK_SEQ, ATTACK_SEQ + 10_000)
    assert not leaked_targets, "an attacker's arm target got through"
    leaked_frames = _frames_from(probe, ATTACK_SEQ, ATTACK_SEQ + 10_000)
    assert not leaked_frames, "an attacker's body frame got through"
    spoofed = [a for a in probe.of("alive") if a["name"] in ("planner", "kinect_top")]
    assert not spoofed, f"a liveliness token was spoofed: {spoofed}"
    during = [s for s in probe.of("state", t_attacks) if s["t"] <= t_after]
    assert during and all(s["status"] == "holding" for s in during), {s["status"] for s in during}
    fusion_h = probe.wait(
        "health", lambda e: e["service"] == "fusion", after_ns=t_after, timeout_s=5.0
    )
    frames_counted = {k: v for k, v in fusion_h["counters"].items() if k.startswith("frames_")}
    assert not any(frames_counted.values()), f"the fusion took attacker frames: {frames_counted}"

    # -- positive controls: the same messages from the hosts allowed to send them ----------------
    ctl_frames = _attack(
        cell,
        "a",
        "sensor-a-own-key",
        tmp_path,
        "--frames",
        "top",
        "--seq",
        str(CONTROL_SEQ),
        "-n",
        "20",
    )
    assert ctl_frames["open"]
    probe.wait(
        "frame",
        lambda f: f["seq"] >= CONTROL_SEQ and f["sensor"] == "top",
        timeout_s=5.0,
        what="sensor A's own frames",
    )
    fusion_h = probe.wait(
        "health",
        lambda e: e["service"] == "fusion" and e["counters"].get("frames_top", 0) > 0,
        timeout_s=10.0,
        what="the fusion counting sensor A's frames",
    )
    ctl_target = _attack(
        cell, "c", "robot-pc-target", tmp_path, "--targets", "--seq", str(CONTROL_SEQ), "-n", "20"
    )
    assert ctl_target["open"] and ctl_target["arm_state_seen"]
    assert _targets_from(probe, CONTROL_SEQ, CONTROL_SEQ + 100)
    tracked = probe.wait(
        "state",
        lambda s: s["status"] == "ok",
        after_ns=t_after,
        timeout_s=5.0,
        what="the arm controller accepting the robot's target",
    )
    figures.update(
        refused={
            "no_cert": no_cert.get("error", "")[:80],
            "plain_tcp": plain.get("error", "")[:80],
            "forged": forged.get("error", "")[:80],
        },
        laptop_sent=laptop["sent"],
        sensor_a_sent=sensor_a["sent"],
        delivered_from_attackers=0,
        control_frames_counted=fusion_h["counters"].get("frames_top", 0),
        control_target_status=tracked["status"],
    )
