"""The robot-bridge service process."""

from __future__ import annotations

from shared.service import Service


class RobotBridgeService(Service):
    """Robot bridge (onboard): behaviour tree of the handover, drivers, safety gate, watchdog."""

    name = "robot-bridge"
