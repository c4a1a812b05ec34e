"""The algorithm modules are pure: no zenoh, no file I/O (the services do both around them).

Documented I/O exceptions, deliberately not in the list: ``handover.robot.model`` (URDF path
lookup) and ``handover.sim.scenario`` (the scenario loader).
"""

from __future__ import annotations

import ast
import importlib.util
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import handover.perception.calibration
import handover.planning

PURE = [
    "handover.spatial",
    *(f"handover.perception.{m}" for m in ("confidence", "fusion", "kalman", "palm", "receiver")),
    *sorted(
        {
            "handover.perception.calibration",
            *(
                f"handover.perception.calibration.{m.name}"
                for m in pkgutil.iter_modules(handover.perception.calibration.__path__)
            ),
        }
    ),
    *sorted(
        {
            "handover.planning",
            *(
                f"handover.planning.{m.name}"
                for m in pkgutil.iter_modules(handover.planning.__path__)
            ),
        }
    ),
    *(
        f"handover.robot.{m}"
        for m in ("controller", "leader_follower", "safety", "loop", "targets", "ik")
    ),
    *(
        f"handover.sim.{m}"
        for m in (
            "geometry",
            "sensor_model",
            "human",
            "world",
            "calibration",
            "arm_dynamics",
            "fast_arm",
        )
    ),
    "handover.bench.lockstep",
    "handover.viz.scene",
]
IO_ATTRS = {"open", "read_text", "write_text", "read_bytes", "write_bytes"}


def source_of(module: str) -> str:
    spec = importlib.util.find_spec(module)
    assert spec is not None and spec.origin is not None, module
    return Path(spec.origin).read_text(encoding="utf-8")


def zenoh_imports(src: str) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.split(".")[0] == "zenoh"]
        elif (
            isinstance(node, ast.ImportFrom)
            and node.level == 0
            and node.module
            and node.module.split(".")[0] == "zenoh"
        ):
            found.append(node.module)
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            arg, f = node.args[0].value, node.func
            name = f.id if isinstance(f, ast.Name) else getattr(f, "attr", "")
            if (
                name in ("import_module", "__import__")
                and isinstance(arg, str)
                and arg.split(".")[0] == "zenoh"
            ):
                found.append(arg)
    return found


def io_calls(src: str) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(src)):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Name) and f.id == "open":
            found.append(f"open() at line {node.lineno}")
        elif isinstance(f, ast.Attribute) and f.attr in IO_ATTRS:
            found.append(f".{f.attr}() at line {node.lineno}")
    return found


# -- the scanner finds what it looks for ----------------------------------------------------------


def test_scanner_detects_zenoh_imports() -> None:
    src = (
        "import zenoh\nimport os, zenoh.ext as z\nfrom zenoh import Session\n"
        "from zenoh.ext import x\nimport importlib\nimportlib.import_module('zenoh')\n"
        "__import__('zenoh')\n"
    )
    assert zenoh_imports(src) == ["zenoh", "zenoh.ext", "zenoh", "zenoh.ext", "zenoh", "zenoh"]
    assert zenoh_imports("import zenohish\nfrom handover.transport import bus\n") == []


def test_scanner_detects_file_io() -> None:
    src = (
        "f = open('x')\nPath('a').read_text()\np.write_text('s')\nio.open('y')\n"
        "q.read_bytes()\nwith path.open() as fh: pass\n"
    )
    assert len(io_calls(src)) == 6
    assert io_calls("x = opener(1)\ny = a.opened\nz = text.read\n") == []


def test_scanner_finds_the_documented_io_exception() -> None:
    assert io_calls(source_of("handover.sim.scenario"))  # the loader reads files: as documented


# -- the pure modules -----------------------------------------------------------------------------


def test_the_list_covers_the_planning_package() -> None:
    assert {"handover.planning.location", "handover.planning.strategy"} <= set(PURE)


def test_the_list_covers_the_calibration_package() -> None:
    parts = ("fit", "horn", "pairing", "hand_eye", "report")
    assert {f"handover.perception.calibration.{m}" for m in parts} <= set(PURE)


@pytest.mark.parametrize("module", PURE)
def test_module_imports_no_zenoh(module: str) -> None:
    assert zenoh_imports(source_of(module)) == []


@pytest.mark.parametrize("module", PURE)
def test_module_does_no_file_io(module: str) -> None:
    assert io_calls(source_of(module)) == []


def test_importing_the_pure_modules_loads_no_zenoh() -> None:
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in PURE)
        + "bad = sorted(m for m in sys.modules if m == 'zenoh' or m.startswith('zenoh.'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "", f"zenoh loaded transitively: {out.stdout.strip()}"


def test_starting_a_service_imports_no_scipy_stats() -> None:
    """scipy.stats costs ~1 s of CPU to import; the services need only two χ² quantiles
    (scipy.special, as scipy.stats computes them: tests/perception/test_drift.py)."""
    code = "import sys, handover.services\nprint('scipy.stats' in sys.modules)\n"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "False"
