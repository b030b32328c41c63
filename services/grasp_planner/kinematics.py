"""Franka Panda kinematics with pinocchio: the 7-DoF arm (fingers locked), FK and damped least-squares IK.

The model is the URDF of ``example-robot-data`` (6.x ships only the robot files, no Python module:
the share folder is found from the installed distribution). The tool frame is ``panda_hand_tcp``,
which is the grasp frame of :mod:`services.grasp_planner` (z approach, y closing).
"""

from __future__ import annotations

import importlib.metadata
import logging
import math
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.geometry import TOOL_FRAME
from shared.robot import PANDA_FINGER_JOINT_NAMES, PANDA_JOINT_NAMES, PANDA_READY_Q

log = logging.getLogger(__name__)

#: Joint acceleration limits, rad/s^2 (Franka datasheet; the URDF carries none).
ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
_URDF_IN_SHARE = Path("example-robot-data/robots/panda_description/urdf/panda.urdf")


def panda_urdf_path() -> Path:
    """The Panda URDF inside the installed ``example-robot-data`` distribution."""
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or []:
        if str(f).endswith(str(_URDF_IN_SHARE)):
            return Path(str(dist.locate_file(f)))
    raise FileNotFoundError(f"{_URDF_IN_SHARE} not found in the example-robot-data distribution")


@dataclass(frozen=True)
class IkResult:
    """``q`` (7,) the last iterate; ``success`` when within tolerance and joint limits."""

    q: np.ndarray
    success: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int


class PandaKinematics:
    """The Panda arm: joint limits, FK of the tool frame, DLS IK with restarts.

    Not thread-safe (one pinocchio ``Data``); use one instance per thread.
    """

    def __init__(self, urdf: Path | None = None) -> None:
        import pinocchio as pin

        self._pin = pin
        full = pin.buildModelFromUrdf(str(urdf or panda_urdf_path()))
        lock = [full.getJointId(name) for name in PANDA_FINGER_JOINT_NAMES]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        self.frame_id = self.model.getFrameId(TOOL_FRAME)
        self.joint_names = [self.model.names[i] for i in range(1, self.model.njoints)]
        if tuple(self.joint_names) != PANDA_JOINT_NAMES:
            raise RuntimeError(f"unexpected Panda joints {self.joint_names}")
        self.lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.upper = np.array(self.model.upperPositionLimit, dtype=float)
        self.velocity_limits = np.array(self.model.velocityLimit, dtype=float)
        self.acceleration_limits = ACCELERATION_LIMITS.copy()

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(7,) -> (4, 4) pose of the tool frame in the world (robot base) frame."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.frame_id].homogeneous.copy()

    def _solve(self, target: object, q0: np.ndarray, max_iters: int, pos_tol_m: float,
               rot_tol_rad: float, damping: float) -> IkResult:
        pin = self._pin
        lower, upper = self.lower, self.upper
        q = np.minimum(np.maximum(q0, lower), upper)
        damped = damping * np.eye(6)
        ep = er = np.inf
        for it in range(1, max_iters + 1):  # about 50 us an iteration: numpy's per-call costs kept low
            pin.framesForwardKinematics(self.model, self.data, q)
            current_to_target = self.data.oMf[self.frame_id].actInv(target)
            err = pin.log6(current_to_target).vector
            ep, er = _norm(err[:3]), _norm(err[3:])
            if ep < pos_tol_m and er < rot_tol_rad:
                return IkResult(q, True, ep, er, it)
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, pin.LOCAL)
            jac = pin.Jlog6(current_to_target.inverse()) @ jac
            dq = jac.T @ np.linalg.solve(jac @ jac.T + damped, err)
            step = _norm(dq)
            if step > 0.5:  # bounded steps keep DLS stable far from the target
                dq *= 0.5 / step
            q = np.minimum(np.maximum(pin.integrate(self.model, q, dq), lower), upper)
        return IkResult(q, False, ep, er, max_iters)

    def ik(self, T_target: np.ndarray, q_seed: np.ndarray | None = None, *, restarts: int = 3,
           max_iters: int = 150, pos_tol_m: float = 1e-3, rot_tol_rad: float = 1e-2,
           damping: float = 1e-2, seed: int = 0) -> IkResult:
        """Tool-frame pose (4, 4) -> joint configuration within limits.

        Tries ``q_seed`` (default :data:`shared.robot.PANDA_READY_Q`), then the ready pose, then random
        configurations (``restarts`` in all, reproducible by ``seed``); returns the first success
        or the best failure.
        """
        pin = self._pin
        target = pin.SE3(np.asarray(T_target, dtype=float))
        seeds = [PANDA_READY_Q if q_seed is None else np.asarray(q_seed, dtype=float)]
        if q_seed is not None:
            seeds.append(PANDA_READY_Q)
        rng = np.random.default_rng(seed)
        while len(seeds) < 1 + restarts:
            seeds.append(rng.uniform(self.lower, self.upper))
        best: IkResult | None = None
        for q0 in seeds:
            res = self._solve(target, q0, max_iters, pos_tol_m, rot_tol_rad, damping)
            if res.success:
                return res
            if best is None or res.position_error_m + 0.1 * res.rotation_error_rad < (
                    best.position_error_m + 0.1 * best.rotation_error_rad):
                best = res
        assert best is not None
        return best


def _norm(v: np.ndarray) -> float:
    """``np.linalg.norm`` of a 1-D float vector (the same sqrt of its dot), without its per-call checks."""
    return math.sqrt(v.dot(v))


_local = threading.local()


def panda() -> PandaKinematics:
    """This thread's Panda model (built once per thread: pinocchio ``Data`` is not thread-safe)."""
    kin = getattr(_local, "panda", None)
    if kin is None:
        kin = _local.panda = PandaKinematics()
    return kin
