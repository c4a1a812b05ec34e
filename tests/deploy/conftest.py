"""Fixtures for the deployment tests: the staged install, the namespaces, one cell per test."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from .cell import (
    Cell,
    Staged,
    apply_sysctl,
    host_files,
    remove_host_files,
    stage,
)
from .netns import Lab, netns_unavailable_reason


@pytest.fixture(scope="session")
def staged(tmp_path_factory: pytest.TempPathFactory) -> Staged:
    """gen-certs.sh + install.sh --destdir for the four hosts (no root needed)."""
    for tool in ("bash", "openssl"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed: cannot stage the deployment")
    return stage(tmp_path_factory.mktemp("deploy"))


@pytest.fixture(scope="session")
def lab(staged: Staged) -> Iterator[Lab]:
    """Hosts A, B, C, L as network namespaces on one bridge; removed at the end, always."""
    why = netns_unavailable_reason()
    if why is not None:
        pytest.skip(f"multi-host tests skipped: {why}")
    lab = Lab()
    dirs: list[Path] = []
    try:
        lab.up()
        dirs = host_files(lab)
        apply_sysctl(lab, staged)
        yield lab
    finally:
        lab.down()
        remove_host_files(dirs)


@pytest.fixture
def cell(lab: Lab, staged: Staged, tmp_path: Path) -> Iterator[Cell]:
    c = Cell(lab, staged, tmp_path)
    try:
        yield c
    finally:
        c.close()
        for h in lab.hosts:  # a test that cut a cable must not leave it cut
            lab.restore(h)


_FIGURES: dict[str, dict[str, object]] = {}


@pytest.fixture
def figures(request: pytest.FixtureRequest) -> dict[str, object]:
    """Measured figures of this test, printed at the end of the run (and kept in its report)."""
    d: dict[str, object] = {}
    _FIGURES[request.node.name] = d
    return d


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if not _FIGURES:
        return
    terminalreporter.section("deployment figures")
    for name, d in _FIGURES.items():
        if d:
            terminalreporter.write_line(f"{name}: {json.dumps(d, sort_keys=True)}")
