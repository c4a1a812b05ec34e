"""The test harness's own rules: how it reads units and env files like systemd does, and how
it says why the multi-host tests cannot run."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

from . import netns
from .cell import INSTALLED_BIN, _per_network_namespace, exec_argv, parse_env_file, parse_unit


def test_env_file(tmp_path: Path) -> None:
    f = tmp_path / "x.env"
    f.write_text("# comment\n; also\n\nA=1\nB = two words \nC=\"quoted value\"\nD='x'\n")
    assert parse_env_file(f) == {"A": "1", "B": "two words", "C": "quoted value", "D": "x"}
    f.write_text("not an assignment\n")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_env_file(f)


def test_unit_parsing(tmp_path: Path) -> None:
    f = tmp_path / "u.service"
    f.write_text(
        "[Unit]\nAfter=a.target\nAfter=b.target\n[Service]\n# c\nExecStart=/bin/x \\\n  --flag\n"
    )
    u = parse_unit(f)
    assert u["Unit.After"] == ["a.target", "b.target"]
    assert u["Service.ExecStart"][0].split() == ["/bin/x", "--flag"]


def test_exec_start_like_systemd() -> None:
    py = [sys.executable, "-m", "handover"]
    env = {"HANDOVER_ARGS": "--set a=1  --set b=2", "ONE": "x y"}
    line = f"{INSTALLED_BIN} run /etc/handover/services/%i.toml $HANDOVER_ARGS ${{ONE}} $UNSET"
    assert exec_argv(line, "fusion", env) == [
        *py,
        "run",
        "/etc/handover/services/fusion.toml",
        "--set",
        "a=1",
        "--set",
        "b=2",
        "x y",
    ]
    sh = exec_argv(f"/bin/sh -c 'exec {INSTALLED_BIN} record -o \"$D/f-%%Y.mcap\"'", None, env)
    assert sh[:2] == ["/bin/sh", "-c"] and sh[2].startswith(f"exec {sys.executable} -m handover")
    assert '"$D/f-%Y.mcap"' in sh[2]


def test_skips_without_root(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    reason = netns.netns_unavailable_reason()
    assert reason is not None and "root" in reason


def test_skips_without_iproute2(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    monkeypatch.setattr(shutil, "which", lambda _: None)
    reason = netns.netns_unavailable_reason()
    assert reason is not None and "ip" in reason


def test_only_network_namespaced_sysctl_files_are_applied_in_a_host_namespace(
    tmp_path: Path,
) -> None:
    repo = Path(__file__).resolve().parents[2] / "deploy/sysctl"
    assert _per_network_namespace(repo / "90-handover.conf")
    assert not _per_network_namespace(repo / "91-handover-rt.conf")  # host-wide: kernel.*
    mixed = tmp_path / "m.conf"
    mixed.write_text("# c\nnet.ipv4.tcp_retries2 = 3\n\nkernel.sched_rt_runtime_us = 950000\n")
    assert not _per_network_namespace(mixed)
