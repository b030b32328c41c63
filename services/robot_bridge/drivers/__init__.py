"""Robot, gripper, camera and person drivers behind one interface (:mod:`.base`); ``sim`` is the default."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from services.robot_bridge.drivers.base import Drivers
from services.robot_bridge.drivers.sim import make_sim_drivers

#: name -> factory(**options) of a driver set; a ROS 2 or libfranka set registers here.
DRIVERS: dict[str, Callable[..., Drivers]] = {"sim": make_sim_drivers}


def make_drivers(name: str, **options: Any) -> Drivers:
    """Build the driver set ``name``; raises ``KeyError`` naming the known ones."""
    if name not in DRIVERS:
        raise KeyError(f"unknown driver {name!r}; known: {sorted(DRIVERS)}")
    return DRIVERS[name](**options)
