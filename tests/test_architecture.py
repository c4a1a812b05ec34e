"""The import architecture: the contracts in pyproject.toml hold, and the graph has no cycle.

- services reach the simulator only through the adapters named ``sim``;
- among the adapters only those named ``sim`` import the simulator;
- the algorithm core (perception, planning, robot) imports no transport, service, adapter,
  tool, benchmark, log or simulator module.

Each check is shown to fail on a deliberate violation, in a copy of the package.
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
# The analyses run in a fresh interpreter with -S and site-packages on PYTHONPATH: no .pth file
# runs, so the import hook of an editable install (scikit-build-core's redirects `handover` to
# this checkout whatever sys.path says) cannot hide the copy under test.
SITE_PACKAGES = os.pathsep.join(site.getsitepackages())


def lint_imports(src: Path) -> subprocess.CompletedProcess[str]:
    """``lint-imports`` over the package found in ``src``, with the project's contracts."""
    code = (
        "import sys; from importlinter.cli import lint_imports; "
        f"sys.exit(lint_imports(config_filename={str(REPO / 'pyproject.toml')!r}, "
        "no_cache=True))"
    )
    return subprocess.run(
        [sys.executable, "-S", "-c", code],
        cwd=src,
        env={"PYTHONPATH": os.pathsep.join((str(src), SITE_PACKAGES)), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def import_cycles(package: str) -> list[list[str]]:
    """Strongly connected components (size > 1) of the module import graph (Tarjan).

    The package is found on ``sys.path`` as importing it would (run it in a fresh process to
    analyse another copy)."""
    graph = grimp.build_graph(package, cache_dir=None)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.find_modules_directly_imported_by(v):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for m in sorted(graph.modules):
        if m not in index:
            visit(m)
    return cycles


@pytest.fixture(scope="module")
def package_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    dst = tmp_path_factory.mktemp("src")
    shutil.copytree(
        SRC / "handover", dst / "handover", ignore=shutil.ignore_patterns("__pycache__")
    )
    return dst


def test_the_contracts_hold() -> None:
    r = lint_imports(SRC)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert r.stdout.count("KEPT") == 3


def cycles_in(src: Path) -> list[list[str]]:
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]); "
        "from tests.test_architecture import import_cycles; "
        "print(json.dumps(import_cycles('handover')))"
    )
    r = subprocess.run(
        [sys.executable, "-S", "-c", code, str(src)],
        cwd=REPO,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": os.pathsep.join((str(REPO), SITE_PACKAGES))},
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    cycles: list[list[str]] = json.loads(r.stdout)
    return cycles


def test_there_is_no_import_cycle() -> None:
    assert cycles_in(SRC) == []


@pytest.mark.parametrize(
    ("module", "line", "contract"),
    [
        (
            "services/kinect.py",
            "from handover.sim.scenario import load_scenario\n",
            "Services reach the simulator only through the adapters named sim BROKEN",
        ),
        (  # the way round: a module that is not a sim adapter but imports the simulator
            "services/planner.py",
            "import handover.viz.scene\n",
            "Services reach the simulator only through the adapters named sim BROKEN",
        ),
        (
            "adapters/sources/k4abt_json.py",
            "import handover.sim.geometry\n",
            "Among the adapters only those named sim import the simulator BROKEN",
        ),
        (
            "planning/location.py",
            "from handover.transport import bus\n",
            "The algorithm core knows nothing of transport, services, adapters or tools BROKEN",
        ),
    ],
)
def test_a_deliberate_violation_is_caught(
    package_copy: Path, module: str, line: str, contract: str
) -> None:
    path = package_copy / "handover" / module
    original = path.read_text()
    path.write_text(original + "\n" + line)  # a module-level import, as static analysis sees it
    try:
        r = lint_imports(package_copy)
    finally:
        path.write_text(original)
    assert r.returncode != 0
    assert contract in r.stdout, r.stdout[-3000:]


def test_a_deliberate_cycle_is_caught(package_copy: Path) -> None:
    path = package_copy / "handover" / "k4abt.py"
    original = path.read_text()
    path.write_text(original + "\nfrom handover.perception import receiver  # noqa\n")
    try:
        cycles = cycles_in(package_copy)
    finally:
        path.write_text(original)
    assert ["handover.k4abt", "handover.perception.receiver"] in cycles
