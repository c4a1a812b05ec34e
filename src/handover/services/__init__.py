"""Service shells: subscribe, decode, call the pure core, encode, publish.

Importing this package registers every service with :mod:`handover.config`.
"""

from handover.services import arm_ctrl, fusion, kinect, planner, world

__all__ = ["arm_ctrl", "fusion", "kinect", "planner", "world"]
