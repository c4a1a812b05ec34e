"""What the instrumented checks in this folder share (imported by them, not run)."""

from __future__ import annotations

from typing import Any

from handover.sim import world as sim_world

__all__ = ["keep_world"]


def keep_world(cur: dict[str, Any]) -> None:
    """From now on each simulated world, as it is made, is also ``cur["world"]`` (its true
    hands are what the checks measure against)."""
    world_init = sim_world.World.__init__

    def init(self: sim_world.World, *args: Any, **kw: Any) -> None:
        world_init(self, *args, **kw)
        cur["world"] = self

    sim_world.World.__init__ = init  # type: ignore[method-assign]
