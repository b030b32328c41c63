"""The safety gate: who may command motion, and which trajectories may run.

Pure functions over numpy; no kinematics library (the bridge must stay light). Every check returns a
:class:`Verdict` with a code a caller can report instead of raising.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from shared.wire.common import JointTrajectory

#: The planner, the only source that may command motion.
MOTION_SOURCE_SERVICE = "grasp-planner"

PANDA_JOINT_NAMES: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, (J,) float64 each: positions in rad, velocities rad/s, accelerations rad/s^2."""

    joint_names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    qdd_max: np.ndarray


#: Franka Emika Panda limits (Franka's robot and interface specifications).
PANDA_LIMITS = JointLimits(
    joint_names=PANDA_JOINT_NAMES,
    q_min=np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]),
    q_max=np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]),
    qd_max=np.array([2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]),
    qdd_max=np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]),
)


class GateCode(StrEnum):
    """Why the gate refused a trajectory (the ``code`` of the error reply and of the event)."""

    NOT_THE_PLANNER = "NOT_THE_PLANNER"
    BAD_TRAJECTORY = "BAD_TRAJECTORY"
    NOT_FINITE = "TRAJECTORY_NOT_FINITE"
    EXPIRED = "TRAJECTORY_EXPIRED"
    JOINT_LIMIT = "JOINT_LIMIT"
    VELOCITY_LIMIT = "VELOCITY_LIMIT"
    ACCELERATION_LIMIT = "ACCELERATION_LIMIT"
    DISCONTINUOUS = "TRAJECTORY_DISCONTINUOUS"
    OUTAGE = "OFFBOARD_OUTAGE"


@dataclass(frozen=True)
class Verdict:
    """``ok`` or a refusal with its ``code``, a sentence, and facts for the report."""

    ok: bool
    code: str = ""
    reason: str = ""
    details: dict[str, str] = field(default_factory=dict)

    @classmethod
    def refuse(cls, code: GateCode, reason: str, **details: object) -> Verdict:
        return cls(False, str(code), reason, {k: str(v) for k, v in details.items()})


ACCEPT = Verdict(True)


# --------------------------------------------------------------------------------------------------
# authority: only the planner's keys, only the planner
# --------------------------------------------------------------------------------------------------


def motion_key_prefixes(robot: str) -> tuple[str, ...]:
    """Keys motion commands may arrive on: the bridge's ``execute`` method and ``heartbeat`` stream
    (pushed by the planner), and the planner's own methods (replies to the bridge's plan requests).
    The router's access control lets only the planner put or reply on them."""
    return (f"aft/{robot}/robot-bridge/rpc/execute", f"aft/{robot}/robot-bridge/stream/heartbeat",
            f"aft/{robot}/{MOTION_SOURCE_SERVICE}/rpc/")


def authorize(key: str, source: str, robot: str) -> Verdict:
    """Accept a motion command only from the planner's keys and from the planner (``service/instance``)."""
    if not key.startswith(motion_key_prefixes(robot)):
        return Verdict.refuse(GateCode.NOT_THE_PLANNER, f"motion commands are not taken on {key}",
                              key=key, source=source)
    if source.split("/", 1)[0] != MOTION_SOURCE_SERVICE:
        return Verdict.refuse(GateCode.NOT_THE_PLANNER,
                              f"{source or 'an anonymous sender'} may not command motion, only "
                              f"{MOTION_SOURCE_SERVICE}", key=key, source=source)
    return ACCEPT


# --------------------------------------------------------------------------------------------------
# the trajectory gate
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GateConfig:
    """Tolerances of the gate. ``max_start_error_rad``: how far the first point may be from the
    current joint positions; ``tolerance``: relative slack on velocity and acceleration limits."""

    limits: JointLimits = PANDA_LIMITS
    max_start_error_rad: float = 0.05
    tolerance: float = 1e-3


def check_trajectory(traj: JointTrajectory, q_now: np.ndarray, config: GateConfig,
                     now_ns: int | None = None) -> Verdict:
    """Refuse ``traj`` unless it is well-formed, finite, valid now, within the joint position,
    velocity and acceleration limits (also between samples), and starts at ``q_now`` (J,) rad."""
    lim = config.limits
    now_ns = time.time_ns() if now_ns is None else now_ns
    if tuple(traj.joint_names) != lim.joint_names:
        return Verdict.refuse(GateCode.BAD_TRAJECTORY, f"joints {traj.joint_names} are not the robot's",
                              expected=",".join(lim.joint_names))
    t, q, qd, qdd = (np.asarray(a, dtype=np.float64) for a in (traj.t_s, traj.q, traj.qd, traj.qdd))
    n, j = len(t), len(lim.joint_names)
    if t.ndim != 1 or n < 2 or any(a.shape != (n, j) for a in (q, qd, qdd)):
        return Verdict.refuse(GateCode.BAD_TRAJECTORY, f"t_s must be (N,) and q, qd, qdd (N, {j}) with N >= 2",
                              shapes=[list(a.shape) for a in (t, q, qd, qdd)])
    if not all(np.isfinite(a).all() for a in (t, q, qd, qdd)):
        return Verdict.refuse(GateCode.NOT_FINITE, "trajectory holds NaN or inf")
    if now_ns > traj.valid_until_ns:
        return Verdict.refuse(GateCode.EXPIRED, f"valid until {traj.valid_until_ns}, now is {now_ns}",
                              late_s=f"{(now_ns - traj.valid_until_ns) / 1e9:.3f}")
    dt = np.diff(t)
    if abs(t[0]) > 1e-9 or (dt <= 0).any():
        return Verdict.refuse(GateCode.BAD_TRAJECTORY, "t_s must start at 0 and increase strictly")
    outside = (q < lim.q_min - 1e-9) | (q > lim.q_max + 1e-9)
    if outside.any():
        i, k = np.argwhere(outside)[0]
        return Verdict.refuse(GateCode.JOINT_LIMIT, f"{lim.joint_names[k]} at {q[i, k]:.4f} rad is outside "
                              f"[{lim.q_min[k]:.4f}, {lim.q_max[k]:.4f}]", sample=i, joint=lim.joint_names[k])
    slack = 1.0 + config.tolerance
    # the sampled velocities, and the mean velocity between samples (catches jumps the samples hide)
    for name, code, values, bound in (
        ("velocity", GateCode.VELOCITY_LIMIT, np.abs(qd), lim.qd_max),
        ("velocity between samples", GateCode.VELOCITY_LIMIT, np.abs(np.diff(q, axis=0)) / dt[:, None],
         lim.qd_max),
        ("acceleration", GateCode.ACCELERATION_LIMIT, np.abs(qdd), lim.qdd_max),
    ):
        ratio = values / bound
        if (ratio > slack).any():
            i, k = np.unravel_index(np.argmax(ratio), ratio.shape)
            return Verdict.refuse(code, f"{lim.joint_names[k]} {name} {values[i, k]:.3f} exceeds {bound[k]:.3f}",
                                  sample=i, joint=lim.joint_names[k])
    start_error = float(np.abs(q[0] - np.asarray(q_now, dtype=np.float64)).max())
    if start_error > config.max_start_error_rad:
        return Verdict.refuse(GateCode.DISCONTINUOUS, f"first point is {start_error:.4f} rad from the current "
                              f"state (at most {config.max_start_error_rad:g})", start_error_rad=f"{start_error:.4f}")
    return ACCEPT
