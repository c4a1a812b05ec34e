"""A real host that lacks its driver fails at once, in one line, before it looks for a router
(``ServiceSettings.preflight``; before, a real sensor or arm service without its SDK waited
for a router first and only then said what was missing)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from handover.cli import main

SERVICES = Path(__file__).resolve().parents[2] / "services"
NO_ROUTER = ["-e", "tcp/127.0.0.1:1"]  # nothing listens there: a service would wait forever


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, float]:
    t0 = time.monotonic()
    rc = main(argv)
    return rc, capsys.readouterr().err.strip(), time.monotonic() - t0


def test_a_real_arm_controller_without_ros_says_so_without_a_router(
    capsys: pytest.CaptureFixture[str],
) -> None:
    try:
        import rospy  # noqa: F401

        pytest.skip("ROS is installed on this host")
    except ImportError:
        pass
    rc, err, _ = _run(["run", str(SERVICES / "arm_ctrl" / "real.toml"), *NO_ROUTER], capsys)
    assert rc == 2
    assert err.startswith("handover run: arm_ctrl cannot start: the baxter backend needs ROS 1")
    assert len(err.splitlines()) == 1


def test_a_real_sensor_with_a_missing_sdk_library_says_so_without_a_router(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lib = tmp_path / "libk4a.so"  # named as the settings require, but not there
    argv = ["run", str(SERVICES / "kinect_top" / "real.toml"), "--set", f"k4abt.k4a_library={lib}"]
    rc, err, _ = _run([*argv, *NO_ROUTER], capsys)
    assert rc == 2
    want = f"kinect_top cannot start: source 'k4abt': k4a_library {lib} does not exist"
    assert err == f"handover run: {want}"
