"""Scene quantities from the simulated scenario (see the package docstring)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from handover.planning.strategy import PlannerParams

if TYPE_CHECKING:
    from handover.sim.scenario import Scenario

__all__ = ["SceneMismatch", "reconcile_planner", "reconcile_planner_with"]

#: Geometry agrees when within this (m): a settings file's decimal rendering, not a change.
_TOL_M = 1e-9


class SceneMismatch(ValueError):
    """Settings contradict the scenario they simulate."""


def reconcile_planner_with(params: PlannerParams, sc: Scenario) -> PlannerParams:
    """``params`` with the box geometry of ``sc`` (the planner's box is None by default: the
    scene's); :class:`SceneMismatch` when ``params`` gives a different one."""
    l_h, _, l_v = sc.box.size_m
    update: dict[str, float] = {}
    for name, value in (("l_h_m", l_h), ("l_v_m", l_v)):
        given = getattr(params, name)
        if given is not None and abs(given - value) > _TOL_M:
            raise SceneMismatch(
                f"planner.{name} = {given:g} m contradicts scenario {sc.name!r}, whose box is "
                f"{' × '.join(f'{v:g}' for v in sc.box.size_m)} m (l_h, depth, l_v): remove "
                f"{name} from the settings or make it {value:g}"
            )
        update[name] = value
    return params.model_copy(update=update)


def reconcile_planner(params: PlannerParams, scenario: str) -> PlannerParams:
    """:func:`reconcile_planner_with` the scenario named (or the file) ``scenario``."""
    from handover.sim.scenario import load_scenario

    return reconcile_planner_with(params, load_scenario(scenario))
