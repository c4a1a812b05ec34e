"""The systemd units: `systemd-analyze verify`, what every unit promises, and the sd_notify
protocol the units rely on (Type=notify, WatchdogSec=) spoken by the commands they start.

`systemd-analyze verify` runs with ``--root`` on a temp root holding the installed units
(``install.sh --destdir``), the host's own unit library (for network-online.target & co),
``/bin/sh`` and a stub ``/opt/handover/venv/bin/handover``: verify checks that ExecStart's
executable exists, and the install prefix is not installed on the machine running the tests.
Any message verify prints (an unknown key is only a warning) fails the test.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from handover.tools.procs import ManagedProcess, free_port

from ..helpers import wait_until
from .cell import HOST_OF, INSTALLED_BIN, NotifySocket, Staged, parse_unit

SYSTEM_UNITS = next(
    (p for p in (Path("/usr/lib/systemd/system"), Path("/lib/systemd/system")) if p.is_dir()), None
)
SERVICE_UNITS = ("handover-router.service", "handover-recorder.service", "handover@.service")


def _instances(staged: Staged) -> list[str]:
    return sorted(
        {
            p.stem
            for h in HOST_OF.values()
            for p in (staged.root(h) / "etc/handover/services").glob("*.toml")
        }
    )


@pytest.fixture(scope="module")
def verify_root(staged: Staged, tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("systemd-analyze") is None or SYSTEM_UNITS is None:
        pytest.skip("systemd-analyze (or the systemd unit library) is not installed")
    root = tmp_path_factory.mktemp("verify-root")
    shutil.copytree(SYSTEM_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    units = root / "etc/systemd/system"
    units.mkdir(parents=True)
    for h in HOST_OF.values():
        d = staged.root(h) / "etc/systemd/system"
        for f in d.glob("*") if d.is_dir() else ():
            shutil.copy(f, units / f.name)
    stub = root / INSTALLED_BIN.lstrip("/")
    stub.parent.mkdir(parents=True)
    stub.write_text("#!/bin/sh\nexit 0\n")
    stub.chmod(0o755)
    (root / "bin").mkdir()
    shutil.copy("/bin/sh", root / "bin/sh")
    return root


def _verify(root: Path, *units: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["systemd-analyze", "verify", f"--root={root}", "--man=no", *units],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_systemd_analyze_verify(verify_root: Path, staged: Staged) -> None:
    units = [
        "handover.target",
        "handover-router.service",
        "handover-recorder.service",
        *(f"handover@{i}.service" for i in _instances(staged)),
    ]
    r = _verify(verify_root, *units)
    assert r.returncode == 0 and not (r.stdout + r.stderr).strip(), (
        f"systemd-analyze verify {' '.join(units)}:\n{r.stdout}{r.stderr}"
    )


def test_verify_catches_a_broken_unit(verify_root: Path) -> None:
    """The check above is not blind: a misspelt key is reported."""
    units = verify_root / "etc/systemd/system"
    text = (units / "handover-router.service").read_text().replace("WatchdogSec=", "WatchdogSecs=")
    (units / "handover-broken.service").write_text(text)
    try:
        r = _verify(verify_root, "handover-broken.service")
        assert "WatchdogSecs" in r.stdout + r.stderr
    finally:
        (units / "handover-broken.service").unlink()


@pytest.mark.parametrize("unit", SERVICE_UNITS)
def test_unit_contract(staged: Staged, unit: str) -> None:
    u = parse_unit(staged.root("robot-pc") / "etc/systemd/system" / unit)
    assert u["Service.Type"] == ["notify"]
    assert float(u["Service.WatchdogSec"][0]) > 0
    assert u["Service.Restart"] == ["on-failure"]
    assert u["Service.User"] == ["handover"] and u["Service.Group"] == ["handover"]
    after = " ".join(u["Unit.After"]).split()
    assert "network-online.target" in after and "network-online.target" in u["Unit.Wants"]
    envs = u["Service.EnvironmentFile"]
    assert any(e.startswith("/etc/handover/") and e.endswith(".env") for e in envs)
    # No optional ("-") environment file: a missing one must fail the start, never fall back.
    assert not [e for e in envs if e.startswith("-")], envs
    assert u["Service.ExecStart"][0].split()[0] in (INSTALLED_BIN, "/bin/sh")
    assert u["Install.WantedBy"] == ["handover.target"]
    if unit == "handover@.service":
        assert "%i" in u["Service.ExecStart"][0]
        assert u["Service.RestartPreventExitStatus"] == ["2"]


def test_each_host_gets_its_units(staged: Staged) -> None:
    def units(h: str) -> set[str]:
        d = staged.root(h) / "etc/systemd/system"
        return {p.name for p in d.glob("*")} if d.is_dir() else set()

    assert units("robot-pc") == {
        "handover.target",
        "handover@.service",
        "handover-router.service",
        "handover-recorder.service",
    }
    assert units("sensor-a") == units("sensor-b") == {"handover.target", "handover@.service"}
    assert units("laptop") == set()
    services = {
        h: sorted(p.stem for p in (staged.root(h) / "etc/handover/services").glob("*"))
        for h in HOST_OF.values()
        if (staged.root(h) / "etc/handover/services").is_dir()
    }
    assert services["robot-pc"] == ["arm_ctrl", "fusion", "planner", "world"]  # --sim: + world
    assert services["sensor-a"] == ["kinect_top"] and services["sensor-b"] == ["kinect_bottom"]
    for h in HOST_OF.values():
        key = staged.root(h) / "etc/handover/tls/host.key"
        assert key.is_file() and (key.stat().st_mode & 0o777) == 0o640, h
        sysctl = {p.name for p in (staged.root(h) / "etc/sysctl.d").glob("*.conf")}
        want = set() if h == "laptop" else {"90-handover.conf", "91-handover-rt.conf"}
        assert sysctl == want, h


# -- sd_notify, as Type=notify and WatchdogSec= need it -----------------------------------------
@pytest.fixture
def notify() -> Iterator[NotifySocket]:
    d = Path(tempfile.mkdtemp(prefix="ho-sd-"))
    s = NotifySocket(d / "notify.sock")
    yield s
    s.close()
    shutil.rmtree(d, ignore_errors=True)


def _supervised(argv: list[str], notify: NotifySocket, log: Path) -> ManagedProcess:
    env = {"NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "1000000"}
    for k in [k for k in os.environ if k.startswith("HANDOVER_ZENOH_")]:
        env[k] = ""
    return ManagedProcess(log.stem, argv, log_path=log, env=env)


def _check_protocol(p: ManagedProcess, notify: NotifySocket) -> None:
    wait_until(lambda: notify.first("READY=1") is not None or not p.alive(), 60.0, "READY=1")
    assert notify.first("READY=1") is not None, p.tail(20)
    ready = notify.first("READY=1") or 0
    # WATCHDOG_USEC=1 s: a ping at least every 0.5 s
    wait_until(lambda: notify.count("WATCHDOG=1") >= 2, 5.0, "two WATCHDOG=1")
    assert all(t >= ready for t, m in notify.messages if m == "WATCHDOG=1")
    p.signal(signal.SIGTERM)  # what `systemctl stop` sends (KillSignal= default)
    assert p.proc.wait(10) == 0, p.tail(20)
    assert notify.first("STOPPING=1") is not None


@pytest.mark.parametrize("command", ["router", "service", "recorder"])
def test_speaks_sd_notify(
    command: str, notify: NotifySocket, router_endpoint: str, tmp_path: Path
) -> None:
    """What each kind of unit runs says READY, pings its watchdog, and STOPPING on SIGTERM."""
    args = {
        "router": ["router", "-l", f"tcp/127.0.0.1:{free_port()}"],
        "service": ["run", "planner", "-e", router_endpoint],
        "recorder": ["record", "-e", router_endpoint, "-o", str(tmp_path / "x.mcap")],
    }[command]
    p = _supervised([sys.executable, "-m", "handover", *args], notify, tmp_path / f"{command}.log")
    try:
        _check_protocol(p, notify)
    finally:
        p.stop()
