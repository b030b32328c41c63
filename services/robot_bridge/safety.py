"""The safety gate: who may command motion, and which trajectories may run.

Authority: a motion command (a trajectory, a heartbeat) counts only if it arrived on the planner's
keys **and** carries a valid signature by the planner's key (:mod:`shared.signing`); the envelope's
``src`` is self-declared and proves nothing.

The trajectory gate checks what the arm will execute, not only the samples it was sent: the path as
the driver interpolates it (:mod:`.interpolation`, the same function the driver follows), sampled at
the driver's control rate (1 kHz, libfranka's), with velocity, acceleration and jerk as the finite
differences a 1 kHz controller sees, from the state the arm is in before the start to rest after the
end, against :data:`PANDA_LIMITS`; and it refuses samples whose ``qd``/``qdd`` disagree with the
finite differences of ``q`` (a driver that interpolates with them would follow another path).

The gate keeps its own copy of the robot's limits on purpose, an independent check: the planner
times its trajectories with the limits of its kinematic model (the URDF via pinocchio), and a check
that read the same numbers from the same place would share its mistakes. So :data:`PANDA_LIMITS`
stays here, not in the kernel's robot model (:mod:`shared.robot`), which gives only the joint names.

Pure functions over numpy; no kinematics library (the bridge must stay light). Every check returns a
:class:`Verdict` with a code a caller can report instead of raising.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from services.robot_bridge.interpolation import Interpolation, cubic_hermite
from shared.errors import ErrorCode
from shared.messages import WireModel
from shared.robot import PANDA_JOINT_NAMES
from shared.signing import SignatureError, Verifier
from shared.wire.common import JointTrajectory

#: The planner, the only service that may command motion.
MOTION_SOURCE_SERVICE = "grasp-planner"


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, (J,) float64 each: positions rad, velocities rad/s, accelerations rad/s^2,
    jerks rad/s^3."""

    joint_names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    qdd_max: np.ndarray
    jerk_max: np.ndarray


#: Franka Emika Panda joint limits, Franka's "Robot and interface specifications" (the values of
#: libfranka's and franka_description's joint limits). The only copy on the bridge.
PANDA_LIMITS = JointLimits(
    joint_names=PANDA_JOINT_NAMES,
    q_min=np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]),
    q_max=np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]),
    qd_max=np.array([2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]),
    qdd_max=np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]),
    jerk_max=np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]),
)


#: The codes of a path outside the robot's limits.
LIMIT_CODES = frozenset({ErrorCode.JOINT_LIMIT, ErrorCode.VELOCITY_LIMIT, ErrorCode.ACCELERATION_LIMIT,
                         ErrorCode.JERK_LIMIT})


@dataclass(frozen=True)
class Verdict:
    """``ok`` or a refusal with its ``code``, a sentence, and facts for the report."""

    ok: bool
    code: str = ""
    reason: str = ""
    details: dict[str, str] = field(default_factory=dict)

    @classmethod
    def refuse(cls, code: ErrorCode, reason: str, **details: object) -> Verdict:
        return cls(False, str(code), reason, {k: str(v) for k, v in details.items()})


ACCEPT = Verdict(True)


# --------------------------------------------------------------------------------------------------
# authority: only the planner's keys, only the planner's signature
# --------------------------------------------------------------------------------------------------


def motion_key_prefixes(robot: str) -> tuple[str, ...]:
    """Keys motion commands may arrive on: the bridge's ``execute`` method and ``heartbeat`` stream
    (pushed by the planner), and the planner's own methods (replies to the bridge's plan requests).
    The router's access control lets only the planner put or reply on them."""
    return (f"aft/{robot}/robot-bridge/rpc/execute", f"aft/{robot}/robot-bridge/stream/heartbeat",
            f"aft/{robot}/{MOTION_SOURCE_SERVICE}/rpc/")


def authorize(command: WireModel, key: str, robot: str, verifier: Verifier, *, use: bool = True) -> Verdict:
    """Accept a motion command (a :class:`JointTrajectory` or a heartbeat) only from the planner's keys
    and signed by a key ``verifier`` trusts (the planner's), once (``use=False``: check only, the
    caller uses the signature up when it carries the command out); a refusal names the fault.

    On ``execute`` and ``heartbeat`` the signature must be one the planner made on its own initiative:
    a trajectory it signed as the answer to somebody's ``plan_trajectory`` request (anyone may ask on
    a bus without access control) does not become a command by being sent to ``execute``."""
    prefixes = motion_key_prefixes(robot)
    if not key.startswith(prefixes):
        return Verdict.refuse(ErrorCode.NOT_THE_PLANNER, f"motion commands are not taken on {key}", key=key)
    try:
        signature = verifier.verify(command, use=use)
    except SignatureError as exc:
        if exc.code == ErrorCode.SIGNATURE_EXPIRED:  # past its time, whoever signed it: the tree plans afresh
            return Verdict.refuse(ErrorCode.TRAJECTORY_EXPIRED, f"signature {exc.message}", key=key, signature=exc.code)
        return Verdict.refuse(ErrorCode.NOT_THE_PLANNER, f"not signed by {MOTION_SOURCE_SERVICE}: {exc.message}",
                              key=key, signature=exc.code)
    if signature.request_id and not key.startswith(prefixes[2]):
        return Verdict.refuse(ErrorCode.NOT_THE_PLANNER, f"signed by {MOTION_SOURCE_SERVICE} as the answer to request "
                              f"{signature.request_id}, not as a command", key=key,
                              signature=ErrorCode.SIGNATURE_NOT_A_COMMAND)
    return Verdict(True, details={"key_id": signature.key_id})


# --------------------------------------------------------------------------------------------------
# the trajectory gate
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GateConfig:
    """Tolerances of the gate.

    ``max_start_error_rad``: how far the first point may be from the current joint positions;
    ``tolerance``: relative slack on the velocity, acceleration and jerk limits; ``position_slack_rad``:
    how far past a joint limit the interpolated path may reach (numerical overshoot); ``max_duration_s``:
    the longest trajectory checked (bounds the gate's work: 1000 samples per second).

    Consistency of the samples, per segment of length ``h`` between samples ``i`` and ``i+1``: a path
    within the acceleration limits has ``|(q[i+1] - q[i]) / h - (qd[i] + qd[i+1]) / 2| <= qdd_max h / 4``,
    one within the jerk limits ``|(qd[i+1] - qd[i]) / h - (qdd[i] + qdd[i+1]) / 2| <= jerk_max h / 4``;
    the gate allows ``consistency_slack`` times those bounds plus ``velocity_slack_rad_s`` /
    ``acceleration_slack_rad_s2`` (rounding of the samples)."""

    limits: JointLimits = PANDA_LIMITS
    max_start_error_rad: float = 0.05
    tolerance: float = 1e-3
    position_slack_rad: float = 1e-4
    max_duration_s: float = 120.0
    consistency_slack: float = 1.25
    velocity_slack_rad_s: float = 1e-3
    acceleration_slack_rad_s2: float = 1e-2


def check_trajectory(traj: JointTrajectory, q_now: np.ndarray, config: GateConfig, *,
                     qd_now: np.ndarray | None = None, interpolation: Interpolation = cubic_hermite,
                     control_period_s: float = 1e-3, now_ns: int | None = None) -> Verdict:
    """Refuse ``traj`` unless it is well-formed, finite, valid now, its samples and its path as
    ``interpolation`` makes it (sampled every ``control_period_s``, entered from ``q_now``/``qd_now``
    (J,), left at rest) stay within the limits, its samples are consistent, and it starts at ``q_now``."""
    lim = config.limits
    now_ns = time.time_ns() if now_ns is None else now_ns
    if tuple(traj.joint_names) != lim.joint_names:
        return Verdict.refuse(ErrorCode.BAD_TRAJECTORY, f"joints {traj.joint_names} are not the robot's",
                              expected=",".join(lim.joint_names))
    t, q, qd, qdd = (np.asarray(a, dtype=np.float64) for a in (traj.t_s, traj.q, traj.qd, traj.qdd))
    n, j = len(t), len(lim.joint_names)
    if t.ndim != 1 or n < 2 or any(a.shape != (n, j) for a in (q, qd, qdd)):
        return Verdict.refuse(ErrorCode.BAD_TRAJECTORY, f"t_s must be (N,) and q, qd, qdd (N, {j}) with N >= 2",
                              shapes=[list(a.shape) for a in (t, q, qd, qdd)])
    if not all(np.isfinite(a).all() for a in (t, q, qd, qdd)):
        return Verdict.refuse(ErrorCode.TRAJECTORY_NOT_FINITE, "trajectory holds NaN or inf")
    if now_ns > traj.valid_until_ns:
        return Verdict.refuse(ErrorCode.TRAJECTORY_EXPIRED, f"valid until {traj.valid_until_ns}, now is {now_ns}",
                              late_s=f"{(now_ns - traj.valid_until_ns) / 1e9:.3f}")
    dt = np.diff(t)
    if abs(t[0]) > 1e-9 or (dt <= 0).any():
        return Verdict.refuse(ErrorCode.BAD_TRAJECTORY, "t_s must start at 0 and increase strictly")
    if t[-1] > config.max_duration_s:
        return Verdict.refuse(ErrorCode.BAD_TRAJECTORY, f"{t[-1]:.1f} s long; the gate checks at most "
                              f"{config.max_duration_s:g} s", duration_s=f"{t[-1]:.3f}")
    qd_now = np.zeros(j) if qd_now is None else np.asarray(qd_now, dtype=np.float64)
    checks = (lambda: check_samples(q, qd, qdd, config),
              lambda: check_path(t, q, qd, qd_now, config, interpolation, control_period_s),
              lambda: check_consistency(t, q, qd, qdd, config))
    for check in checks:
        verdict = check()
        if not verdict.ok:
            return verdict
    start_error = float(np.abs(q[0] - np.asarray(q_now, dtype=np.float64)).max())
    if start_error > config.max_start_error_rad:
        return Verdict.refuse(ErrorCode.TRAJECTORY_DISCONTINUOUS, f"first point is {start_error:.4f} rad from the "
                              f"current state (at most {config.max_start_error_rad:g})",
                              start_error_rad=f"{start_error:.4f}")
    return ACCEPT


def check_samples(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, config: GateConfig) -> Verdict:
    """Refuse a sample (N, J) outside the position, velocity or acceleration limits."""
    lim = config.limits
    outside = (q < lim.q_min - config.position_slack_rad) | (q > lim.q_max + config.position_slack_rad)
    if outside.any():
        i, k = np.argwhere(outside)[0]
        return Verdict.refuse(ErrorCode.JOINT_LIMIT, f"{lim.joint_names[k]} at {q[i, k]:.4f} rad is outside "
                              f"[{lim.q_min[k]:.4f}, {lim.q_max[k]:.4f}]", sample=i, joint=lim.joint_names[k])
    for name, code, values, bound in (("velocity", ErrorCode.VELOCITY_LIMIT, qd, lim.qd_max),
                                      ("acceleration", ErrorCode.ACCELERATION_LIMIT, qdd, lim.qdd_max)):
        ratio = np.abs(values) / bound
        if (ratio > 1.0 + config.tolerance).any():
            i, k = np.unravel_index(np.argmax(ratio), ratio.shape)
            return Verdict.refuse(code, f"{lim.joint_names[k]} {name} {values[i, k]:.3f} exceeds {bound[k]:g} at "
                                  f"sample {i}", sample=i, joint=lim.joint_names[k])
    return ACCEPT


#: Ticks the gate evaluates at once (bounds its memory: 8192 x J x 8 bytes per array).
_CHUNK_TICKS = 8192


def check_path(t_s: np.ndarray, q: np.ndarray, qd: np.ndarray, qd_now: np.ndarray, config: GateConfig,
               interpolation: Interpolation, control_period_s: float) -> Verdict:
    """The path a controller ticking every ``control_period_s`` commands: positions ``interpolation``
    gives at the ticks from 0 to the end, entered with velocity ``qd_now`` (J,) and held at rest after
    the end; velocity, acceleration and jerk are its finite differences. Refuses a path where one of
    them leaves :attr:`GateConfig.limits`, reporting the worst tick (of the first 8.2 s that have one)."""
    lim, dt = config.limits, control_period_s
    last = int(np.ceil(t_s[-1] / dt - 1e-9)) + 3  # three ticks at rest after the end
    slack = 1.0 + config.tolerance
    for lo in range(0, last + 1, _CHUNK_TICKS):
        ticks = np.arange(lo - 3, min(lo + _CHUNK_TICKS, last + 1))
        times = ticks * dt
        pos, _, _ = interpolation(t_s, q, qd, times)  # clamped to the ends: at rest after the last sample
        before = ticks < 0
        pos[before] = q[0] + times[before, None] * qd_now
        vel = np.diff(pos, axis=0) / dt
        acc = np.diff(vel, axis=0) / dt
        jerk = np.diff(acc, axis=0) / dt
        pos, vel, acc, times = pos[3:], vel[2:], acc[1:], times[3:]
        beyond = np.maximum(lim.q_min - pos, pos - lim.q_max)
        if (beyond > config.position_slack_rad).any():
            i, k = np.unravel_index(np.argmax(beyond), beyond.shape)
            return Verdict.refuse(ErrorCode.JOINT_LIMIT, f"{lim.joint_names[k]} reaches {pos[i, k]:.4f} rad at "
                                  f"t={times[i]:.3f} s, outside [{lim.q_min[k]:.4f}, {lim.q_max[k]:.4f}], on the path "
                                  f"the driver follows", t_s=f"{times[i]:.3f}", joint=lim.joint_names[k],
                                  value=f"{pos[i, k]:.4f}")
        for name, unit, code, values, bound in (
            ("velocity", "rad/s", ErrorCode.VELOCITY_LIMIT, vel, lim.qd_max),
            ("acceleration", "rad/s^2", ErrorCode.ACCELERATION_LIMIT, acc, lim.qdd_max),
            ("jerk", "rad/s^3", ErrorCode.JERK_LIMIT, jerk, lim.jerk_max),
        ):
            ratio = np.abs(values) / bound
            if (ratio > slack).any():  # the worst of the first stretch of ticks that has one
                i, k = np.unravel_index(np.argmax(ratio), ratio.shape)
                return Verdict.refuse(
                    code, f"{lim.joint_names[k]} {name} reaches {abs(values[i, k]):.3f} {unit} at t={times[i]:.3f} s "
                    f"({ratio[i, k]:.2f}x its limit {bound[k]:g}) on the path the driver follows at "
                    f"{1 / dt:.0f} Hz", t_s=f"{times[i]:.3f}", joint=lim.joint_names[k], value=f"{values[i, k]:.4f}",
                    limit=f"{bound[k]:g}")
    return ACCEPT


def check_consistency(t_s: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                      config: GateConfig) -> Verdict:
    """Refuse samples whose ``qd`` (``qdd``) disagree with the finite differences of ``q`` (``qd``)
    beyond the bounds of :class:`GateConfig`."""
    lim = config.limits
    h = np.diff(t_s)[:, None]
    for name, unit, values, derivative, bound, abs_slack in (
        ("qd", "rad/s", q, qd, lim.qdd_max, config.velocity_slack_rad_s),
        ("qdd", "rad/s^2", qd, qdd, lim.jerk_max, config.acceleration_slack_rad_s2),
    ):
        error = np.abs(np.diff(values, axis=0) / h - (derivative[:-1] + derivative[1:]) / 2)
        allowed = config.consistency_slack * bound * h / 4 + abs_slack
        if (error > allowed).any():
            i, k = np.argwhere(error > allowed)[0]
            return Verdict.refuse(
                ErrorCode.TRAJECTORY_INCONSISTENT, f"{lim.joint_names[k]} {name} at samples {i}, {i + 1} disagrees "
                f"with the finite difference by {error[i, k]:.4f} {unit} (at most {allowed[i, k]:.4f})",
                sample=i, joint=lim.joint_names[k], error=f"{error[i, k]:.4f}")
    return ACCEPT
