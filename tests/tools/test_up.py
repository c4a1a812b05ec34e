"""``handover up``: the distributed system succeeds, its log replays, it agrees with lockstep."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from handover.bench.lockstep import SimSettings, run_handover
from handover.logs.mcap_io import ReadReport, iter_log
from handover.logs.replay import replay
from handover.perception.fusion import FusionParams
from handover.sim.scenario import load_scenario
from handover.tools.launcher import UpOptions, run_up

#: The distributed run is real-time and not bit-reproducible, so it is given the first three
#: seeds (from 1 up) on which the lockstep simulation of the same method delivers: the same
#: receiver and sensor errors. With the fitted sensor model a palms-up delivery lands within a
#: few cm of the 5 cm tolerance, and on a loaded machine the real-time run missed two in a
#: row once (exp 3, weighted: wrong_location twice); three attempts, never more.
CANDIDATE_SEEDS = range(1, 13)


def lockstep_delivering_seeds(experiment: int, method: str, n: int = 3) -> Iterator[int]:
    """The first ``n`` of them, each found only when the one before was not enough (the
    distributed run usually delivers on the first)."""
    sc = load_scenario("default")
    found = 0
    for seed in CANDIDATE_SEEDS:
        ls = run_handover(sc, experiment, seed, SimSettings(fusion=FusionParams(method=method)))
        if ls.success:
            found += 1
            yield seed
            if found == n:
                return
    assert found, f"the lockstep delivers on none of seeds {list(CANDIDATE_SEEDS)}"


@pytest.mark.slow
# Each method in one palms-up and one palms-down experiment, one with the hands held in place
# and one with them moved: the eight pairs took 452 s of a 1620 s suite run, these four half.
@pytest.mark.parametrize(
    ("experiment", "method"), [(1, "weighted"), (2, "kalman"), (3, "kalman"), (4, "weighted")]
)
def test_handover_up_succeeds_and_agrees_with_lockstep(
    experiment: int, method: str, tmp_path: Path
) -> None:
    attempts = []
    for seed in lockstep_delivering_seeds(experiment, method):
        rec = tmp_path / f"up-{seed}.mcap" if experiment == 3 else None
        r = run_up(
            UpOptions(
                experiment=experiment,
                method=method,
                seed=seed,
                record=rec,
                log_dir=tmp_path / f"logs-{seed}",
                timeout_s=90,
            )
        )
        assert not r.died, f"services died: {r.died}"
        assert r.outcome is not None, "no outcome"
        attempts.append((seed, r.outcome.reason))
        if r.outcome.success:
            break
    else:
        pytest.fail(f"exp {experiment} {method}: lockstep delivers, up did not: {attempts}")
    # Not the same duration: in real time the services' scheduling on a loaded machine adds
    # seconds (5.9 s against the lockstep's 1.6 s, once), so a bound on it would be a
    # wall-clock bound.
    assert r.outcome.duration_s is not None and r.outcome.reason == "delivered"
    if rec is not None:
        report = ReadReport()
        keys = {x.key for x in iter_log(rec, report=report)}
        assert report.complete
        for k in (
            "handover/sensors/top/body",
            "handover/sensors/bottom/body",
            "handover/fusion/hands",
            "handover/arm/target",
            "handover/arm/state",
            "handover/planner/events",
            "handover/sim/truth",
            "handover/sim/outcome",
        ):
            assert k in keys, k
        from handover.tools.procs import ManagedProcess, free_port, handover_cmd, wait_for_port
        from handover.transport.bus import open_session
        from handover.transport.zenoh_config import ZenohSettings

        port = free_port()
        ep = f"tcp/127.0.0.1:{port}"
        with ManagedProcess("router", handover_cmd("router", "-l", ep)):
            wait_for_port("127.0.0.1", port)
            s = open_session(ZenohSettings(connect=(ep,)))
            stats = replay(s, rec, rate=None)
            s.close()
        assert stats.published == report.messages


def test_up_prints_its_router_endpoint_before_the_services_start(tmp_path: Path) -> None:
    import select
    import signal
    import subprocess

    from handover.tools.procs import free_port, handover_cmd
    from handover.transport.bus import Bus
    from handover.transport.zenoh_config import ZenohSettings
    from tests.helpers import wait_until

    port = free_port()
    argv = handover_cmd("up", "--port", str(port), "--log-dir", str(tmp_path), "--timeout", "120")
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 60.0)
        assert ready, "handover up printed nothing"
        line = proc.stdout.readline()
        ep = f"tcp/127.0.0.1:{port}"
        assert line.startswith(f"router: {ep}  (attach: handover monitor -e {ep}"), line
        # a laptop attaches there: the router's liveliness token answers
        with Bus(ZenohSettings(connect=(ep,)), "probe") as bus:
            wait_until(lambda: "router" in bus.alive_services(1.0), 20, "router token")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
