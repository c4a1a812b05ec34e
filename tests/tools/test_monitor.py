"""`handover monitor` and `handover echo` against a live bus: what a laptop sees."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

from handover.keys import FUSED_HANDS, HEALTH, key
from handover.msgs import FusedHands, Health
from handover.perception.fusion import FusionEngine, FusionParams
from handover.sim.calibration import build_sim_calibration
from handover.sim.scenario import load_scenario
from handover.sim.world import sim_stream
from handover.tools.monitor import RED, Monitor
from tests.helpers import BusFactory, make_frame, wait_until


def _fused_hands(n: int) -> list[FusedHands]:
    cal = build_sim_calibration(load_scenario("default"), sim_stream(0, "calibration"))
    engine = FusionEngine(("top", "bottom"), cal, FusionParams(method="weighted"))
    out = []
    t0 = time.time_ns()
    for i in range(n):
        for sid in ("top", "bottom"):
            got = engine.on_frame(make_frame(i, sid, seed=i, t_ns=t0 + i * 33_000_000), t0)
            if got is not None:
                out.append(got)
    assert out
    return out


def _health(name: str, i: int) -> Health:
    now = time.time_ns()
    return Health(
        service=name,
        host="test",
        pid=1,
        started_ns=now,
        stamp_ns=now,
        status="ok",
        counters={"received": i},
        loop_rate_hz=30.0,
    )


def test_monitor_shows_keys_alive_services_weights_and_bad_payloads(
    bus_factory: BusFactory,
) -> None:
    mon = Monitor(bus_factory("laptop"))
    svc = bus_factory("fusion_x")
    svc.declare_alive()
    pub = svc.publisher(FUSED_HANDS, FusedHands, block=True)
    hands = _fused_hands(10)
    wait_until(lambda: mon.alive.get("fusion_x") is True, 5, "liveliness of fusion_x")
    for h in hands:
        pub.put(h)
    wait_until(lambda: mon.hands is not None, 5, "fused hands at the monitor")
    pub.put_raw(b"\xc1 not msgpack")
    wait_until(lambda: mon.bad == 1, 5, "the bad payload counted")
    text = mon.render()
    row = next(line for line in text.splitlines() if line.startswith(FUSED_HANDS))
    assert "FusedHands" in row
    assert float(row.split()[1]) > 0.0  # a rate over the last two seconds
    assert "alive: " in text and "fusion_x" in text.split("alive: ")[1].splitlines()[0]
    assert "fusion (weighted):" in text and "top=" in text and "bottom=" in text
    assert "undecodable samples: 1" in text
    svc.close()
    wait_until(lambda: mon.alive.get("fusion_x") is False, 5, "fusion_x gone")
    assert "gone: fusion_x" in mon.render()


def test_monitor_marks_a_simulated_part_simulated(bus_factory: BusFactory) -> None:
    mon = Monitor(bus_factory("laptop"))
    real, sim = bus_factory("fusion_real"), bus_factory("kinect_sim")
    real.declare_alive()
    sim.declare_alive(simulated=True)  # what a service with a simulated adapter declares
    wait_until(
        lambda: mon.alive.get("fusion_real") is True and mon.alive.get("kinect_sim") is True,
        5,
        "both tokens",
    )
    text = mon.render(color=False)
    alive = text.split("alive: ")[1].splitlines()[0]
    assert "kinect_sim SIMULATED" in alive and "fusion_real SIMULATED" not in alive
    assert "SIMULATED: kinect_sim" in text
    red = mon.render(color=True)
    assert f"{RED}SIMULATED" in red  # in red on a terminal
    sim.close()
    wait_until(lambda: mon.alive.get("kinect_sim") is False, 5, "kinect_sim gone")
    assert "SIMULATED" not in mon.render(color=False).split("alive: ")[1].splitlines()[0]


def test_echo_prints_json_lines_and_monitor_once(
    router_endpoint: str, bus_factory: BusFactory
) -> None:
    me = bus_factory("health_src")
    pub = me.publisher(key(HEALTH, service="health_src"), Health, block=True)
    stop = threading.Event()

    def publish() -> None:
        i = 0
        while not stop.wait(0.05):
            pub.put(_health("health_src", i))
            i += 1

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    try:
        echo = subprocess.run(
            [sys.executable, "-m", "handover", "echo", "handover/health/*", "-n", "3",
             "--timeout", "20", "-e", router_endpoint],
            capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        assert echo.returncode == 0, echo.stderr
        lines = [json.loads(x) for x in echo.stdout.splitlines()]
        assert len(lines) == 3
        assert all(x["key"] == "handover/health/health_src" for x in lines)
        assert lines[0]["status"] == "ok" and "received" in lines[0]["counters"]
        mon = subprocess.run(
            [sys.executable, "-m", "handover", "monitor", "--once", "1.5", "-e", router_endpoint],
            capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        assert mon.returncode == 0, mon.stderr
        assert "handover/health/health_src" in mon.stdout and "Health" in mon.stdout
        nothing = subprocess.run(
            [sys.executable, "-m", "handover", "echo", "handover/nothing/here", "-n", "1",
             "--timeout", "1", "-e", router_endpoint],
            capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        assert nothing.returncode == 1  # asked for one message, none came
    finally:
        stop.set()
        th.join(5)


def test_monitor_shows_which_sensor_drifted_by_how_much_and_since_when(
    bus_factory: BusFactory,
) -> None:
    from handover.perception.drift import DriftState, drift_gauges

    mon = Monitor(bus_factory("laptop"))
    svc = bus_factory("fusion")
    pub = svc.publisher(key(HEALTH, service="fusion"), Health, block=True)
    since = time.mktime((2026, 12, 16, 10, 11, 12, 0, 0, -1))
    state = DriftState("bottom", "top", True, int(since * 1e9), 82.0, 29.4, 99.0, 2.8, 60, 1)
    health = _health("fusion", 1).model_copy(update={"gauges": drift_gauges((state,))})
    pub.put(health)
    wait_until(lambda: mon.fusion_health is not None, 5, "fusion health at the monitor")
    line = next(x for x in mon.render().splitlines() if x.startswith("calibration"))
    assert line == (
        "calibration DRIFT: bottom flagged since 10:11:12: 99 mm, 2.8° (statistic 82, flags "
        "above 29)"
    )
    # an applied refinement resolved it: still flagged, delivery allowed
    resolved = drift_gauges((state,)) | {"drift_bottom_resolved": 1.0}
    pub.put(health.model_copy(update={"gauges": resolved}))
    wait_until(lambda: "resolved by an applied" in mon.render(), 5, "the resolution")
    line = next(x for x in mon.render().splitlines() if x.startswith("calibration"))
    assert line.startswith("calibration: bottom flagged since 10:11:12, resolved by an applied")
    assert "(delivery allowed; verifying)" in line
    # refine.hold_until_polished: resolved, but held while the refinement is polished
    pub.put(health.model_copy(update={"gauges": resolved | {"drift_bottom_held": 1.0}}))
    wait_until(lambda: "polished" in mon.render(), 5, "the hold")
    line = next(x for x in mon.render().splitlines() if x.startswith("calibration"))
    assert "(delivery held while the refinement is polished)" in line
    ok = DriftState("bottom", "top", False, None, 3.0, 29.4, 8.0, 0.2, 60, 1)
    pub.put(health.model_copy(update={"gauges": drift_gauges((ok,)) | {"drift_bottom_held": 1.0}}))
    wait_until(lambda: "being polished" in mon.render(), 5, "the hold after the flag cleared")
    pub.put(health.model_copy(update={"gauges": drift_gauges((ok,))}))
    wait_until(
        lambda: "agrees with the reference:" in mon.render(), 5, "the cleared flag at the monitor"
    )
    # the accelerometers: which one tilted
    from handover.perception.tilt import TiltState, tilt_gauges

    tilts = (
        TiltState("top", True, True, 2.64, None),
        TiltState("bottom", True, False, 0.01, None),
    )
    pub.put(health.model_copy(update={"gauges": drift_gauges((state,)) | tilt_gauges(tilts)}))
    wait_until(lambda: "accelerometers:" in mon.render(), 5, "the tilt line at the monitor")
    line = next(x for x in mon.render().splitlines() if x.startswith("accelerometers"))
    assert line == "accelerometers: bottom 0.01°, top 2.64° TILTED from their calibrated up"
    svc.close()
