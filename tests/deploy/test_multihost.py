"""The cell across four hosts (network namespaces), started from the installed units, and its
faults: a sensor PC's cable cut, the fusion killed, the router killed, the recorder killed, a
flood of bad sensor data. Every process talks TLS with its host's certificate through the
router's access control, exactly as deployed (deploy/zenoh/*.json5).
"""

from __future__ import annotations

import json
import math
import re
import sys
import threading
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
import zenoh

from handover.logs.mcap_io import ReadReport, iter_log
from handover.logs.replay import replay
from handover.perception.drift import DriftParams
from handover.sim.scenario import load_scenario
from handover.tools.procs import ManagedProcess
from handover.transport.bus import Bus
from handover.transport.zenoh_config import ZenohSettings

from ..helpers import wait_until
from .cell import (
    SERVICE_NAMES,
    Cell,
    ProbeLog,
    Staged,
    excursion,
    parse_unit,
    start_cell,
    workspace,
)

pytestmark = [pytest.mark.netns, pytest.mark.slow]

TOP, BOTTOM = 0, 1  # index of each sensor in FusedHands.sensor_ids ("top", "bottom")
STALENESS_MS = 100.0  # services/fusion/config.toml [fusion] staleness_ms
HEARTBEAT_MS = 50.0  # fusion heartbeat_hz = 20


def _entered(probe: ProbeLog, state: str, cell: Cell, timeout_s: float = 60.0) -> int:
    """Wall time (ns) the planner entered ``state``."""
    e = probe.wait(
        "event",
        lambda e: e["to"] == state,
        timeout_s=timeout_s,
        what=f"planner → {state}",
        alive=cell.check_alive,
    )
    return int(e["t"])


def _outcome(
    probe: ProbeLog, cell: Cell, timeout_s: float = 60.0, check: list[str] | None = None
) -> dict[str, Any]:
    return probe.wait(
        "outcome",
        timeout_s=timeout_s,
        what="the judge's verdict",
        alive=lambda: cell.check_alive(check),
    )


def _assert_in_workspace(states: list[dict[str, Any]], staged: Staged) -> dict[str, Any]:
    lo, hi = workspace(staged)
    ex = excursion(states, lo, hi)
    assert ex["n"] > 0, "no arm state seen"
    assert ex["margin_m"] >= 0.0, f"a gripper left the workspace {lo}..{hi}: {ex}"
    return ex


def _health(probe: ProbeLog, service: str, after_ns: int, cell: Cell) -> dict[str, Any]:
    return probe.wait(
        "health",
        lambda e: e["service"] == service,
        after_ns=after_ns,
        timeout_s=10.0,
        what=f"health of {service}",
        alive=lambda: cell.check_alive(list(SERVICE_NAMES)),
    )


#: The drift test decides nothing on fewer frames in its window (DriftParams.min_window_frames).
MIN_WINDOW_FRAMES = DriftParams().min_window_frames


def _drift_seen(probe: ProbeLog) -> dict[str, Any]:
    """What the fusion's health said of the bottom sensor's drift test over the run."""
    fh = [h for h in probe.of("health") if h["service"] == "fusion"]
    assert fh, "no health from the fusion"
    return {
        "healths": len(fh),
        "flags": max(h["counters"].get("drift_flagged", 0) for h in fh),
        "max_flag": max(h["gauges"].get("drift_bottom_flag", 0.0) for h in fh),
        "max_frames": max(h["gauges"].get("drift_bottom_frames", 0.0) for h in fh),
        "max_stat": max(h["gauges"].get("drift_bottom_stat", 0.0) for h in fh),
        "threshold": max(h["gauges"].get("drift_bottom_threshold", 0.0) for h in fh),
    }


# -- the nominal run ---------------------------------------------------------------------------
def test_handover_across_hosts(
    cell: Cell, staged: Staged, tmp_path: Path, figures: dict[str, object]
) -> None:
    """Sensors on A and B, everything else on C, the laptop watching: a handover succeeds."""
    t0 = time.time_ns()
    probe = start_cell(cell, recorder=True, scenario=_cell_scenario(tmp_path))
    ready = {n: round(((cell.procs[n].ready_ns() or t0) - t0) / 1e9, 2) for n in SERVICE_NAMES}
    out = _outcome(probe, cell)
    assert out["success"], f"handover failed across hosts: {out}"

    # the laptop: a client that may only subscribe, sees the whole cell
    mon = cell.start_tool(
        "l", "monitor", [sys.executable, "-m", "handover", "monitor", "--once", "2", "--no-clear"]
    )
    assert mon.proc.proc.wait(30) == 0, mon.proc.tail(20)
    text = (cell.logs / "monitor.log").read_text()
    for k in (
        "handover/fusion/hands",
        "handover/arm/state",
        "handover/sensors/top/body",
        "handover/sensors/bottom/body",
    ):
        assert k in text, f"the laptop's monitor does not show {k}:\n{text}"
    alive_line = next((ln for ln in text.splitlines() if ln.startswith("alive:")), "")
    for n in SERVICE_NAMES:
        assert n in alive_line, f"the laptop does not see {n} alive: {alive_line!r}"

    hands = probe.of("hands")
    assert hands and all(h["ids"] == ["top", "bottom"] for h in hands)
    ex = _assert_in_workspace(probe.of("state"), staged)
    drift = _drift_seen(probe)
    # nothing was moved: the drift test ran (full windows) and never flagged
    assert drift["max_frames"] >= MIN_WINDOW_FRAMES, f"the drift test never had a window: {drift}"
    assert drift["flags"] == 0 and drift["max_flag"] == 0.0, f"a false drift flag: {drift}"
    # systemd's view: every service said READY=1, then pinged its watchdog
    for n in (*SERVICE_NAMES, "router"):
        assert cell.procs[n].notify.count("WATCHDOG=1") >= 1, f"{n} never pinged its watchdog"
    figures.update(
        ready_s=ready,
        duration_s=round(out["duration"], 2),
        gripper=out["detail"],
        excursion=ex,
        drift=drift,
        wall_to_verdict_s=round((out["t"] - t0) / 1e9, 1),
    )


# -- B's cable cut mid-handover ------------------------------------------------------------------
def test_sensor_cable_cut(
    cell: Cell, staged: Staged, tmp_path: Path, figures: dict[str, object]
) -> None:
    probe = start_cell(cell, frames=True, scenario=_cell_scenario(tmp_path))
    pid_b = cell.procs["kinect_bottom"].pid
    _entered(probe, "track", cell)
    t_cut = time.time_ns()
    cell.lab.cut("b")
    last_b = max(e["t"] for e in probe.of("frame") if e["sensor"] == "bottom" and e["t"] <= t_cut)
    stale = probe.wait(
        "hands",
        lambda e: e["stale"][BOTTOM] and e["host"] >= t_cut,
        after_ns=t_cut,
        timeout_s=5.0,
        what="B marked stale",
    )
    detect_ms = (stale["host"] - t_cut) / 1e6
    since_frame_ms = (stale["host"] - last_b) / 1e6
    # within the staleness limit of B's last frame, plus one fusion output
    assert since_frame_ms <= STALENESS_MS + HEARTBEAT_MS + 50.0, (detect_ms, since_frame_ms)

    out = _outcome(probe, cell, check=["fusion", "planner", "arm_ctrl", "world"])
    assert out["success"], f"palms-down handover on A alone failed: {out}"
    during = [h for h in probe.of("hands", stale["t"]) if h["t"] <= out["t"]]
    assert during and all(h["stale"][BOTTOM] for h in during), "B came back while cut?"
    assert all(not h["stale"][TOP] for h in during), "the fusion lost A while B was cut"
    rate = len(during) / max((during[-1]["t"] - during[0]["t"]) / 1e9, 1e-3)
    assert rate > 20.0, f"fused hands at {rate:.0f} Hz while B was cut"

    # keep the cable out until the router has given B up (lease), then plug it back
    gone = probe.wait(
        "alive",
        _is_down("kinect_bottom"),
        after_ns=t_cut,
        timeout_s=15.0,
        what="router dropping B",
    )
    t_restore = time.time_ns()
    cell.lab.restore("b")
    back = probe.wait(
        "hands",
        lambda e: not e["stale"][BOTTOM],
        after_ns=t_restore,
        timeout_s=10.0,
        what="B back in the fusion",
    )
    recover_s = (back["host"] - t_restore) / 1e9
    assert recover_s <= 3.0, f"B back in the fusion {recover_s:.2f} s after the link returned"
    assert cell.procs["kinect_bottom"].pid == pid_b and cell.procs["kinect_bottom"].alive()
    figures.update(
        detect_ms=round(detect_ms, 1),
        stale_after_last_frame_ms=round(since_frame_ms, 1),
        fused_hz_during_cut=round(rate, 1),
        lease_drop_s=round((gone["t"] - t_cut) / 1e9, 2),
        recover_s=round(recover_s, 2),
        outcome=out["reason"],
        duration_s=round(out["duration"], 2),
    )


# -- fusion killed mid-handover ----------------------------------------------------------------
def _hold_start(targets: list[dict[str, Any]], until_ns: int, tol_m: float = 1e-4) -> int | None:
    """First target time after which every target up to ``until_ns`` stays where it is."""
    ts = [e for e in targets if e["t"] <= until_ns]
    if not ts:
        return None
    last = ts[-1]
    start = None
    for e in reversed(ts):
        d = max(abs(a - b) for a, b in zip(e["l"] + e["r"], last["l"] + last["r"], strict=True))
        if d > tol_m:
            break
        start = e
    return int(start["t"]) if start is not None else None


def _cell_scenario(tmp_path: Path, extra_s: float = 0.0) -> Path:
    """The default scene with the spec-sheet tracker model, and the judge's time limit extended
    by ``extra_s``.

    These tests are about the deployment's faults, not perception accuracy: with the fitted
    tracker model (the default) about one palms-down delivery in five misses the 5 cm
    tolerance (Table I), so a single run here would fail on perception, not on the cell.
    The limit models how long a receiver holds out their arms; a test that stalls the cell on
    purpose (the fusion's RestartSec plus its Python start-up, several seconds on a loaded
    2-core machine) must not turn that outage into a timeout of the simulated person.
    """
    text = (resources.files("handover.scenarios") / "default.toml").read_text()
    limit = load_scenario("default").judge.time_limit_s
    patched, n = re.subn(
        r"(?m)^time_limit_s\s*=\s*[0-9.]+", f"time_limit_s = {limit + extra_s}", text
    )
    assert n == 1, "default.toml has no judge time_limit_s line"
    patched, n = re.subn(r'(?m)^sensor_model\s*=\s*"fitted"', 'sensor_model = "prior"', patched)
    assert n == 1, "default.toml has no sensor_model line"
    path = tmp_path / f"cell-{extra_s:g}.toml"
    path.write_text(patched)
    assert load_scenario(path).judge.time_limit_s == limit + extra_s
    return path


def test_fusion_killed(
    cell: Cell, staged: Staged, tmp_path: Path, figures: dict[str, object]
) -> None:
    # 90 s: the outage is RestartSec plus the fusion's Python start-up, 5-7 s on a quiet
    # machine and more than the 30 s once allowed under CI's load (a timeout there)
    probe = start_cell(cell, scenario=_cell_scenario(tmp_path, extra_s=90.0))
    others = {n: cell.procs[n].pid for n in SERVICE_NAMES if n != "fusion"}
    others["router"] = cell.procs["router"].pid
    t_track = _entered(probe, "track", cell)
    # let the arm move towards the hands a little first
    probe.wait("target", after_ns=t_track + 200_000_000, timeout_s=5.0)
    t_kill = time.time_ns()
    cell.procs["fusion"].proc.kill9()
    gone = probe.wait(
        "alive",
        _is_down("fusion"),
        after_ns=t_kill,
        timeout_s=5.0,
        what="fusion's liveliness token gone",
    )
    # the arm holds: targets freeze (planner) ...
    observe_until = t_kill + 1_500_000_000
    probe.wait("state", after_ns=observe_until, timeout_s=5.0)
    hold_ns = _hold_start(probe.of("target", t_kill), observe_until)
    assert hold_ns is not None, "the arm target never froze after the fusion died"
    hold_ms = (hold_ns - t_kill) / 1e6
    # The planner freezes the target once the fusion's liveliness token goes (at the latest
    # once fused hands are silent for hands_timeout_s); the arm controller then servos to that
    # constant target (its own 200 ms watchdog is for a silent planner, which this is not).
    assert hold_ms <= 200.0, f"arm held {hold_ms:.0f} ms after the kill"
    held = _target_at(probe, hold_ns)
    # ... and the arm goes no further: the grippers close in on the held target (the
    # controller's setpoint is rate-limited and, on a loaded 2-core machine, behind the
    # planner), never wander further from it than they were, settle on it and stay there.
    settled = probe.wait(
        "state",
        lambda e: _from_held(e, held, "p") <= 0.01,
        after_ns=hold_ns,
        timeout_s=5.0,
        what="the grippers settling on the held target",
    )
    on_the_way = [e for e in probe.of("state", hold_ns) if e["t"] <= settled["t"]]
    start_m = _from_held(on_the_way[0], held, "p")
    worst_m = max(_from_held(e, held, "p") for e in on_the_way)
    assert worst_m <= start_m + 0.01, (
        f"the grippers moved away from the held target: {start_m:.3f} m → {worst_m:.3f} m"
    )
    # systemd restarts it after RestartSec=
    unit = parse_unit(staged.root("robot-pc") / "etc/systemd/system/handover@.service")
    threading.Event().wait(
        max(0.0, t_kill / 1e9 + float(unit["Service.RestartSec"][0]) - time.time())
    )
    t_restart = time.time_ns()
    still = [e for e in probe.of("state", settled["t"]) if e["t"] <= t_restart]
    drift = max((_from_held(e, held, "p") for e in still), default=0.0)
    # 2 cm: the servo (2 Hz, ζ = 0.7) overshoots a step of up to ~10 cm by a few mm per arm
    assert drift <= 0.02, f"grippers strayed {drift * 100:.1f} cm from the held target"
    cell.start_unit("c", "handover@.service", "fusion", extra=cell.extras["fusion"])
    ready = cell.wait_ready(["fusion"], 60.0)["fusion"]
    resumed = probe.wait(
        "target",
        lambda e: max(abs(a - b) for a, b in zip(e["l"] + e["r"], held, strict=True)) > 1e-3,
        after_ns=ready,
        timeout_s=15.0,
        what="the arm moving again",
    )
    out = _outcome(probe, cell, timeout_s=150.0)
    for n, pid in others.items():
        assert cell.procs[n].pid == pid and cell.procs[n].alive(), f"{n} was restarted or died"
    figures.update(
        token_gone_ms=round((gone["t"] - t_kill) / 1e6, 1),
        hold_ms=round(hold_ms, 1),
        settle_after_hold_s=round((settled["t"] - hold_ns) / 1e9, 2),
        drift_while_held_m=round(drift, 4),
        fusion_restart_to_ready_s=round((ready - t_restart) / 1e9, 2),
        resume_after_ready_s=round((resumed["t"] - ready) / 1e9, 2),
        outcome=out["reason"],
        duration_s=out["duration"],
    )
    assert out["success"], (
        f"the handover did not complete after the fusion restart: {out}; figures: {figures}"
    )


def _from_held(state: dict[str, Any], held: list[float], what: str) -> float:
    """Largest distance (m) of either gripper (``what`` "p") or either setpoint ("t") of an
    arm state from the held target (``_target_at``: left xyz then right xyz)."""
    return max(
        math.dist(state[what + "l"], held[:3]),
        math.dist(state[what + "r"], held[3:]),
    )


def _target_at(probe: ProbeLog, t_ns: int) -> list[float]:
    e = next(e for e in probe.of("target", t_ns))
    return list(e["l"]) + list(e["r"])


def _is_up(name: str) -> Callable[[dict[str, Any]], bool]:
    return lambda e: bool(e["name"] == name and e["up"])


def _is_down(name: str) -> Callable[[dict[str, Any]], bool]:
    return lambda e: bool(e["name"] == name and not e["up"])


# -- router killed --------------------------------------------------------------------------------
def test_router_killed(
    cell: Cell, staged: Staged, tmp_path: Path, figures: dict[str, object]
) -> None:
    probe = start_cell(cell, recorder=True, scenario=_cell_scenario(tmp_path))
    pids = {n: cell.procs[n].pid for n in (*SERVICE_NAMES, "recorder")}
    _entered(probe, "approach", cell)
    t_kill = time.time_ns()
    cell.procs["router"].proc.kill9()
    # systemd would restart it after RestartSec=
    unit = parse_unit(staged.root("robot-pc") / "etc/systemd/system/handover-router.service")
    threading.Event().wait(float(unit["Service.RestartSec"][0]))
    t_start = time.time_ns()
    cell.start_unit("c", "handover-router.service", name="router")
    t_ready = cell.wait_ready(["router"], 30.0)["router"]
    # The router accepts sessions as soon as it listens, a little before it says READY=1.
    back: dict[str, float] = {}
    for n in (*SERVICE_NAMES, "recorder"):
        e = probe.wait(
            "alive",
            _is_up(n),
            after_ns=t_start,
            timeout_s=20.0,
            what=f"{n} back on the bus",
            alive=cell.check_alive,
        )
        back[n] = round((e["t"] - t_start) / 1e9, 2)
    hands = probe.wait("hands", after_ns=t_start, timeout_s=10.0, what="fused hands again")
    state = probe.wait("state", after_ns=t_start, timeout_s=10.0, what="arm state again")
    out = _outcome(probe, cell)
    for n, pid in pids.items():
        assert cell.procs[n].alive() and cell.procs[n].pid == pid, f"{n} crashed or restarted"
    ex = _assert_in_workspace(probe.of("state"), staged)
    figures.update(
        outage_s=round((t_start - t_kill) / 1e9, 2),
        router_ready_after_start_s=round((t_ready - t_start) / 1e9, 2),
        reconnect_after_start_s=back,
        hands_after_start_s=round((hands["t"] - t_start) / 1e9, 2),
        state_after_start_s=round((state["t"] - t_start) / 1e9, 2),
        outcome=out["reason"],
        success=out["success"],
        excursion=ex,
    )


# -- recorder killed ---------------------------------------------------------------------------
def test_recorder_killed(
    cell: Cell, router_endpoint: str, tmp_path: Path, figures: dict[str, object]
) -> None:
    probe = start_cell(cell, recorder=True, scenario=_cell_scenario(tmp_path))
    _entered(probe, "track", cell)
    t_kill = time.time_ns()
    cell.procs["recorder"].proc.kill9()
    m = re.search(r"recording \S+ into (\S+\.mcap)", cell.procs["recorder"].proc.tail(50))
    assert m, "the recorder did not say where it records"
    path = Path(m.group(1))
    report = ReadReport()
    recs = list(iter_log(path, None, report))
    assert recs, f"{path}: nothing readable"
    last_ns = max(r.log_ns for r in recs)
    lost_s = (t_kill - last_ns) / 1e9
    assert lost_s <= 1.0, f"the killed recorder lost its last {lost_s:.2f} s"
    keys = {r.key for r in recs}
    for k in ("handover/sensors/top/body", "handover/fusion/hands", "handover/arm/state"):
        assert k in keys
    out = _outcome(probe, cell, check=list(SERVICE_NAMES))  # the rest never noticed

    # The torn file replays, into a separate router on this machine: every message arrives.
    got = [0]
    lock = threading.Lock()

    def on(_: zenoh.Sample) -> None:
        with lock:
            got[0] += 1

    settings = ZenohSettings(connect=(router_endpoint,))
    with Bus(settings, "replay-check") as sink:
        sub = sink.session.declare_subscriber("handover/**", on)
        with Bus(settings, "replayer") as src:
            stats = replay(src.session, path, rate=None)
            wait_until(lambda: got[0] >= len(recs), 10.0, "every replayed message")
        sub.undeclare()
    assert stats.published == len(recs) and stats.truncated
    assert got[0] == len(recs), f"replayed {got[0]} of {len(recs)} messages"
    # ...and with the command an operator would use
    rp = ManagedProcess(
        "replay",
        [sys.executable, "-m", "handover", "replay", str(path), "--fast", "-e", router_endpoint],
        log_path=tmp_path / "replay.log",
    )
    assert rp.proc.wait(60) == 0, rp.tail(20)
    cli = json.loads(rp.tail(1))
    assert cli["published"] == len(recs) and cli["truncated"], cli
    figures.update(
        messages=len(recs),
        lost_s=round(lost_s, 3),
        truncated=report.truncated,
        outcome=out["reason"],
        replayed=got[0],
        size_kb=path.stat().st_size // 1024,
    )


# -- a flood of bad sensor data --------------------------------------------------------------------
FLOOD_RATE_HZ = 250.0
FLOOD_S = 4.0


def test_sensor_flood(
    cell: Cell, staged: Staged, tmp_path: Path, figures: dict[str, object]
) -> None:
    probe = start_cell(cell, frames=True, scenario=_cell_scenario(tmp_path))
    pids = cell.pids()
    t_approach = _entered(probe, "approach", cell)
    base = _health(probe, "fusion", t_approach, cell)["counters"]
    inject = str(Path(__file__).with_name("inject.py"))
    for host, sid, other, marker in (("a", "top", "bottom", 101), ("b", "bottom", "top", 102)):
        cell.start_tool(
            host,
            f"flood-{sid}",
            [
                sys.executable,
                inject,
                "flood",
                "--sensor-id",
                sid,
                "--foreign",
                other,
                "--rate",
                str(FLOOD_RATE_HZ),
                "--duration",
                str(FLOOD_S),
                "--marker",
                str(marker),
                "--out",
                str(tmp_path / f"flood-{sid}.json"),
            ],
        )
    for sid in ("top", "bottom"):
        p = cell.procs[f"flood-{sid}"]
        assert p.proc.proc.wait(FLOOD_S + 30) == 0, p.proc.tail(20)
    t_end = time.time_ns()
    sent = {
        sid: json.loads((tmp_path / f"flood-{sid}.json").read_text()) for sid in ("top", "bottom")
    }
    out = _outcome(probe, cell, check=list(SERVICE_NAMES))
    after = _health(probe, "fusion", t_end + 1_000_000_000, cell)["counters"]
    delta = {k: after.get(k, 0) - base.get(k, 0) for k in after}
    for k in ("malformed", "duplicate", "out_of_order", "future"):
        assert delta.get(k, 0) > 0, f"fusion counted no {k} drops: {delta}"
    for n, pid in pids.items():
        if n in SERVICE_NAMES or n == "router":
            assert cell.procs[n].alive() and cell.procs[n].pid == pid, f"{n} went down"
    # the access control kept each host to its own key
    frames = probe.of("frame")
    assert not [f for f in frames if f["key"].endswith("/bottom/body") and f["sensor"] == "top"]
    assert not [f for f in frames if f["key"].endswith("/top/body") and f["sensor"] == "bottom"]
    ex = _assert_in_workspace(probe.of("state"), staged)
    counted = {
        k: v
        for k, v in delta.items()
        if k.startswith(("malformed", "duplicate", "out_of_order", "future", "overwritten")) and v
    }
    figures.update(
        sent=sent,
        fusion_drops=counted,
        outcome=out["reason"],
        success=out["success"],
        excursion=ex,
        raw_seen_by_probe=len(
            [r for r in probe.of("raw") if r["key"].startswith("handover/sensors/")]
        ),
    )
