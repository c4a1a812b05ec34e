"""Adapters: where the services meet the outside world, real or simulated.

Each adapter is one module with its own settings, chosen by an explicit table (never by an
import side effect):

- :data:`handover.adapters.sources.SOURCES` — where a sensor service's body frames come from
  (``k4abt`` live Azure Kinect; ``k4abt-json``, ``csv``, ``replay`` recordings; ``sim``).
- :data:`handover.adapters.arm.BACKENDS` — the arms the controller drives (``baxter``, ``sim``).
- :data:`handover.adapters.calibration.PROVIDERS` — where the fusion's calibration comes from
  (``file``, ``sim``).

Every entry says what it is (:class:`AdapterKind`): ``hardware`` talks to a real device,
``recording`` plays back a file, ``simulation`` runs our simulator. A real deployment
(``deployment = "real"`` in a service's settings) accepts hardware only (the calibration: a
file); a simulated part says so in its health and its liveliness token. Only the modules named
``sim`` import :mod:`handover.sim` (``tests/test_architecture.py`` keeps it so).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["AdapterKind", "AdapterSpec", "preflight_adapter"]

AdapterKind = Literal["hardware", "recording", "simulation"]


@dataclass(frozen=True, slots=True)
class AdapterSpec:
    """One row of an adapter table: the name used in settings, what it is, its module."""

    name: str
    kind: AdapterKind
    module: str
    summary: str


def preflight_adapter(spec: AdapterSpec, settings: object) -> None:
    """Run the adapter module's ``preflight(settings)``, if it has one: what it needs on this
    host (a driver, an SDK, a file), checked before any connection; ``ValueError`` saying
    what is missing. Importing the module does not touch the hardware."""
    import importlib

    check = getattr(importlib.import_module(spec.module), "preflight", None)
    if check is not None:
        check(settings)
