"""A run's identity: which sources make up the simulation (``bench/runs.py``)."""

from __future__ import annotations

import shutil
from pathlib import Path

from handover.bench.runs import _package_root, code_version, simulation_sources, source_version


def _installed_copy(tmp_path: Path) -> Path:
    """The package as a non-editable install lays it out: in a site-packages directory beside
    other distributions, one of them a namespace package (no ``__init__.py``)."""
    site = tmp_path / "site-packages"
    shutil.copytree(
        _package_root(), site / "handover", ignore=shutil.ignore_patterns("__pycache__", "*.so")
    )
    (site / "nspkg" / "sub").mkdir(parents=True)
    (site / "nspkg" / "sub" / "mod.py").write_text("import numpy\n")
    return site / "handover"


def test_the_sources_are_the_lockstep_and_what_it_imports(tmp_path: Path) -> None:
    root = _installed_copy(tmp_path)
    files = {str(f.relative_to(root)) for f in simulation_sources(root)}
    for needed in ("bench/lockstep.py", "sim/world.py", "sim/sensor_model.py",
                   "perception/fusion.py", "planning/strategy.py", "msgs/base.py",
                   "sim/__init__.py", "_fastarm.cpp"):  # fmt: skip
        assert needed in files, needed
    # services, the command line and the recorder are not the simulation
    assert not any(f.startswith(("cli/", "services/", "logs/")) for f in files), files
    assert source_version(root) == code_version()  # the copy is the same code


def test_an_edit_anywhere_in_the_simulation_changes_the_version(tmp_path: Path) -> None:
    root = _installed_copy(tmp_path)
    before = source_version(root)
    for rel in ("bench/lockstep.py", "sim/human.py"):
        f = root / rel
        f.write_text(f.read_text() + "\n# an edit\n")
        after = source_version(root)
        assert after != before, rel
        before = after
    cli = root / "cli" / "__init__.py"
    cli.write_text(cli.read_text() + "\n# not the simulation\n")
    assert source_version(root) == before
