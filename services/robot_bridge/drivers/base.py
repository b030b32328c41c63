"""The driver interface: what the bridge needs from a robot, and what a ROS 2 or libfranka driver
implements.

The bridge runs one asyncio loop and ticks its behaviour tree at ~50 Hz; every driver method here is
called from that loop and **must return at once** (a real driver runs its own control thread or ROS 2
executor and only exchanges state with these methods under a lock).

Arm (:class:`ArmDriver`)
    ``execute(traj, hold_until_s)`` starts following a time-parameterised joint trajectory now,
    replacing any motion in progress; the trajectory has already passed the safety gate. The driver
    interpolates it with ``interpolation`` (:mod:`..interpolation`) every ``control_period_s``
    (libfranka: 1 kHz joint position or velocity callback; ROS 2: a ``FollowJointTrajectory`` goal to
    ``joint_trajectory_controller``): the gate checks exactly that path, so a driver that follows a
    trajectory any other way must name its own interpolation here.
    ``keepalive(hold_until_s)`` moves the deadline: past ``hold_until_s`` (driver clock) the driver
    stops **by itself**, so a stalled bridge stops the robot (libfranka: stop commanding and let the
    motion finish at zero velocity; ROS 2: cancel the goal / ``cmd_timeout``).
    ``stop(reason)`` stops now and holds position, within the robot's own deceleration limits.
    ``state()`` returns the measured joints and the status of the last motion.
Gripper (:class:`GripperDriver`)
    ``move(width_m)`` opens or closes to a width; ``grasp(width_m)`` closes on an object of that
    width (``franka::Gripper::grasp`` / ``control_msgs/GripperCommand``); ``state()`` tells whether
    an object is held.
Camera (:class:`CameraDriver`)
    ``capture(scene)`` returns one registered RGB-D frame (``realsense2_camera`` topics, or a scene
    file in sim); blocking I/O, so the bridge calls it in a worker thread.
Person (:class:`PersonSensor`)
    ``hand_position()`` is a single-shot hand detection (HaMeR-like, world frame) or ``None``;
    ``pulling()`` says the person pulls the held object (wrist force/torque or gripper finger force
    above a threshold).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from services.robot_bridge.interpolation import Interpolation
from shared.wire.common import Frame, JointTrajectory

MotionStatus = Literal["idle", "moving", "finished", "stopped"]


@dataclass(frozen=True)
class ArmState:
    """Measured state at ``t_s`` (driver clock, s): ``q``/``qd`` (J,) rad, rad/s; the last motion's
    ``plan_id`` and ``motion`` (``stopped`` = ended before its last point, ``stop_reason`` says why)."""

    t_s: float
    q: np.ndarray
    qd: np.ndarray
    motion: MotionStatus = "idle"
    plan_id: str = ""
    stop_reason: str = ""


@dataclass(frozen=True)
class GripperState:
    """Finger opening ``width_m``; ``moving`` while a command runs; ``holding`` an object."""

    width_m: float
    moving: bool
    holding: bool


class ArmDriver(Protocol):
    """A position-controlled arm following time-parameterised joint trajectories."""

    joint_names: tuple[str, ...]
    control_period_s: float
    interpolation: Interpolation

    def now_s(self) -> float:
        """The driver's monotonic clock, s."""
        ...

    def state(self) -> ArmState: ...

    def execute(self, traj: JointTrajectory, hold_until_s: float) -> None: ...

    def keepalive(self, hold_until_s: float) -> None: ...

    def stop(self, reason: str) -> None: ...


class GripperDriver(Protocol):
    """A parallel-jaw gripper."""

    max_width_m: float

    def move(self, width_m: float) -> None: ...

    def grasp(self, width_m: float) -> None: ...

    def state(self) -> GripperState: ...


class CameraDriver(Protocol):
    """An RGB-D camera registered in the world (robot base) frame."""

    def capture(self, scene: str | None = None) -> Frame: ...


class PersonSensor(Protocol):
    """What the robot perceives of the person it hands the object to."""

    def hand_position(self) -> np.ndarray | None:
        """The palm centre, (3,) float64 world metres, or ``None`` when no hand is seen."""
        ...

    def pulling(self) -> bool: ...


@dataclass
class Drivers:
    """One robot's driver set, as the bridge uses it."""

    name: str
    arm: ArmDriver
    gripper: GripperDriver
    camera: CameraDriver
    person: PersonSensor
