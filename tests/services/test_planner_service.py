"""The planner service stepped in-process over real zenoh: it holds the arm the moment the
fusion's liveliness token goes, and follows the hands again once it is back."""

from __future__ import annotations

import time

from handover import codec
from handover.keys import ARM_STATE, ARM_TARGET, FUSED_HANDS
from handover.msgs import ArmState, ArmTarget, FusedHands
from handover.services.planner import PlannerService, PlannerSettings
from tests.helpers import BusFactory, planner_params, wait_until
from tests.planning.test_strategy import arm_state, fused, gp


def test_holds_when_the_fusion_token_goes(bus_factory: BusFactory) -> None:
    bus = bus_factory("planner_test")
    svc = PlannerService(
        PlannerSettings(name="planner_test", planner=planner_params(approach_enabled=False)), bus
    )
    driver = bus_factory("driver")
    hands_pub = driver.publisher(FUSED_HANDS, FusedHands)
    arm_pub = driver.publisher(ARM_STATE, ArmState)
    targets: list[tuple[int, ArmTarget]] = []
    driver.subscribe(
        ARM_TARGET,
        ArmTarget,
        mode="fifo",
        depth=10_000,
        wake=False,
        on_sample=lambda s: targets.append(
            (time.monotonic_ns(), codec.decode(ArmTarget, s.payload))
        ),
    )

    stepped_at: list[int] = [0]

    def tick() -> None:
        now = time.time_ns()
        hands_pub.put(fused(now))
        arm_pub.put(arm_state())
        time.sleep(0.01)  # the planner's 100 Hz period; the messages cross the router meanwhile
        stepped_at[0] = time.time_ns()
        svc.step(stepped_at[0])

    def tick_until(cond, what: str) -> None:  # type: ignore[no-untyped-def]
        wait_until(lambda: (tick(), cond())[1], 10.0, what)

    # without the fusion alive the planner never follows hands, however fresh they look
    for _ in range(60):
        tick()
    assert svc.core.state != "track"
    wait_until(lambda: bool(targets), 5.0, "a target")
    assert len({gp(a.left).translation_m.tobytes() for _, a in targets}) == 1
    assert svc.health()[0] == "degraded" and "not alive" in svc.health()[1]

    fusion = bus_factory("fusion")
    fusion.declare_alive("fusion")
    tick_until(lambda: svc.core.state == "track", "track")
    tick_until(lambda: len(targets) > 20, "targets")
    assert svc.health()[0] == "ok"
    # a target says when its hands reached the planner and when it left the planner
    recent = [a for _, a in targets[-10:]]
    assert all(0 < a.source_recv_ns <= a.published_ns for a in recent)
    assert all(a.source_stamp_ns > 0 for a in recent)
    moving = gp(targets[-1][1].left).distance_to_m(gp(targets[-10][1].left))
    assert moving > 1e-3, "not following the hands"

    fusion.close()  # the token goes, as when the process is killed (zenoh drops it at once)
    tick_until(lambda: svc.core.hands_silent, "hold")
    # Fresh hands kept arriving: at the step that froze the target the newest hands were
    # younger than hands_timeout_s, so the timeout cannot have frozen it; the token did.
    assert svc._hands is not None and not svc._fusion_up
    hands_age_s = (stepped_at[0] - svc._hands.recv_ns) / 1e9
    assert hands_age_s < svc.core.p.hands_timeout_s, hands_age_s
    n = len(targets)
    for _ in range(30):
        tick()
    wait_until(lambda: len(targets) >= n + 25, 5.0, "held targets")
    held = [gp(a.left) for _, a in targets[n + 2 :]]
    assert all(p == held[0] for p in held), "the target moved while the fusion was gone"
    assert "not alive" in svc.health()[1]

    back = bus_factory("fusion2")
    back.declare_alive("fusion")
    tick_until(lambda: svc.core.state == "track" and not svc.core.hands_silent, "resume")
    m = len(targets)
    for _ in range(20):
        tick()
    wait_until(lambda: len(targets) >= m + 15, 5.0, "targets after resuming")
    assert gp(targets[-1][1].left) != held[0], "did not resume after the fusion came back"
