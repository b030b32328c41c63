"""Joint trajectories through labelled waypoints, time-parameterised with toppra under the Panda's limits.

Waypoints are gripper poses (solved by IK, seeded by the previous configuration) or joint
configurations. A ``linear`` pose waypoint is reached along a straight Cartesian line (position
lerp, rotation slerp, IK every ``max_step_m`` / ``max_step_rad``) so approach and lift stay on their
axis; other segments are straight lines in joint space. The dense joint path is a cubic spline in
the path parameter s (arc length in joint space); toppra (constant-acceleration parametrizer) finds
the fastest timing under the velocity and acceleration limits times the requested scales, and the
samples are then checked and, where interpolation between toppra's grid points exceeds a limit,
the whole timing is stretched uniformly so every sample respects the limits.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from services.grasp_planner.checks import PlannerInputError, check_joints, check_pose
from services.grasp_planner.kinematics import PandaKinematics
from shared.errors import ErrorCode

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WaypointSpec:
    """A gripper pose ``T_world_grasp`` (4, 4) or a configuration ``q`` (7,), with a label."""

    label: str
    T_world_grasp: np.ndarray | None = None
    q: np.ndarray | None = None
    linear: bool = True


@dataclass(frozen=True)
class TrajectoryPlan:
    """Samples ``t_s`` (T,), ``q``/``qd``/``qdd`` (T, 7); where each waypoint is passed (W,) and (W, 7)."""

    t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    waypoint_t_s: np.ndarray
    waypoint_q: np.ndarray
    labels: list[str]


def _interpolate_poses(a: np.ndarray, b: np.ndarray, max_step_m: float, max_step_rad: float) -> list[np.ndarray]:
    """Poses from ``a`` (excluded) to ``b`` (included) along a straight line with slerped rotation."""
    import pinocchio as pin

    rel = a[:3, :3].T @ b[:3, :3]
    omega = pin.log3(rel)
    n = max(1, int(np.ceil(max(np.linalg.norm(b[:3, 3] - a[:3, 3]) / max_step_m,
                               np.linalg.norm(omega) / max_step_rad))))
    out = []
    for f in np.linspace(0.0, 1.0, n + 1)[1:]:
        T = np.eye(4)
        T[:3, :3] = a[:3, :3] @ pin.exp3(f * omega)
        T[:3, 3] = (1 - f) * a[:3, 3] + f * b[:3, 3]
        out.append(T)
    return out


def _joint_line(a: np.ndarray, b: np.ndarray, max_step_rad: float) -> list[np.ndarray]:
    n = max(1, int(np.ceil(np.max(np.abs(b - a)) / max_step_rad)))
    return [a + f * (b - a) for f in np.linspace(0.0, 1.0, n + 1)[1:]]


def resolve_path(q_start: np.ndarray, waypoints: list[WaypointSpec], kin: PandaKinematics, *,
                 max_step_m: float = 0.02, max_step_rad: float = 0.05,
                 max_jump_rad: float = 0.5) -> tuple[np.ndarray, list[int]]:
    """Dense joint path (P, 7) from ``q_start`` through the waypoints and the path index of each."""
    q_prev = check_joints(q_start, kin.lower, kin.upper, "q_start")
    path, index = [q_prev], []
    for w in waypoints:
        if w.q is not None:
            target = check_joints(w.q, kin.lower, kin.upper, f"waypoint {w.label!r}")
            path += _joint_line(q_prev, target, max_step_rad)
        elif w.T_world_grasp is not None:
            T = check_pose(w.T_world_grasp, f"waypoint {w.label!r}")
            if w.linear:
                for pose in _interpolate_poses(kin.fk(q_prev), T, max_step_m, max_step_rad * 4):
                    res = kin.ik(pose, q_prev, restarts=0)
                    if not res.success or np.max(np.abs(res.q - q_prev)) > max_jump_rad:
                        raise PlannerInputError(ErrorCode.UNREACHABLE,
                                                f"no straight-line path to waypoint {w.label!r}",
                                                {"waypoint": w.label, "position_error_m": res.position_error_m})
                    q_prev = res.q
                    path.append(q_prev)
            else:
                res = kin.ik(T, q_prev)
                if not res.success:
                    raise PlannerInputError(ErrorCode.UNREACHABLE, f"waypoint {w.label!r} is out of reach",
                                            {"waypoint": w.label, "position_error_m": res.position_error_m})
                path += _joint_line(q_prev, res.q, max_step_rad)
        else:
            raise PlannerInputError(ErrorCode.MISSING_FIELD,
                                    f"waypoint {w.label!r} has neither T_world_grasp nor q", {"waypoint": w.label})
        q_prev = path[-1]
        index.append(len(path) - 1)
    return np.asarray(path), index


def _sample(traj: object, times: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of ``traj`` stretched in time by ``k`` at the stretched ``times``."""
    base = times / k
    return traj(base), traj(base, 1) / k, traj(base, 2) / k**2  # type: ignore[operator]


def time_parameterise(path: np.ndarray, index: list[int], velocity_limits: np.ndarray,
                      acceleration_limits: np.ndarray, sample_dt_s: float,
                      labels: list[str]) -> TrajectoryPlan:
    """toppra on the spline through ``path`` (P, 7); samples every ``sample_dt_s`` within the limits."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    keep = np.concatenate([[True], steps > 1e-6])
    s_all = np.concatenate([[0.0], np.cumsum(steps)])
    s_way = s_all[index]
    path, ss = path[keep], s_all[keep]
    if len(path) < 2:  # every waypoint is the start: stay
        t = np.array([0.0, sample_dt_s])
        q = np.repeat(path[:1], 2, axis=0)
        return TrajectoryPlan(t, q, np.zeros_like(q), np.zeros_like(q), np.zeros(len(index)),
                              np.repeat(path[:1], len(index), axis=0), labels)
    if len(path) == 2:  # a spline needs three knots: add the midpoint
        path = np.stack([path[0], path.mean(axis=0), path[1]])
        ss = np.array([0.0, ss[1] / 2, ss[1]])
    spline = ta.SplineInterpolator(ss, path)
    grid = np.unique(np.concatenate([np.linspace(0.0, ss[-1], int(np.clip(2 * len(ss), 100, 1000))), s_way]))
    instance = algo.TOPPRA([constraint.JointVelocityConstraint(np.stack([-velocity_limits, velocity_limits], 1)),
                            constraint.JointAccelerationConstraint(
                                np.stack([-acceleration_limits, acceleration_limits], 1))],
                           spline, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    traj = instance.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise PlannerInputError(ErrorCode.TRAJECTORY_FAILED, "toppra found no feasible time parameterisation",
                                {"return_code": str(instance.problem_data.return_code)})
    sd = np.asarray(instance.problem_data.sd_vec)
    t_grid = np.concatenate([[0.0], np.cumsum(2 * np.diff(grid) / np.maximum(sd[1:] + sd[:-1], 1e-12))])
    duration = float(traj.duration)
    k = 1.0
    for _ in range(4):
        total = k * duration
        times = np.concatenate([np.arange(0.0, total, sample_dt_s), [total]])
        dense = np.linspace(0.0, total, max(int(total / 1e-3), 200))
        q, qd, qdd = _sample(traj, times, k)
        _, qd_d, qdd_d = _sample(traj, dense, k)
        ratio = max(float(np.max(np.abs(np.vstack([qd, qd_d])) / velocity_limits)),
                    float(np.sqrt(np.max(np.abs(np.vstack([qdd, qdd_d])) / acceleration_limits))))
        if ratio <= 1.0:
            break
        k *= ratio * 1.001
    else:
        raise PlannerInputError(ErrorCode.TRAJECTORY_FAILED, "could not bring the samples within the limits")
    if k > 1.0:
        log.debug("timing stretched by %.4f to respect the limits between toppra grid points", k)
    waypoint_t = k * np.interp(s_way, grid, t_grid)
    return TrajectoryPlan(times, q, qd, qdd, waypoint_t, np.atleast_2d(traj(waypoint_t / k)), labels)


def plan_trajectory(q_start: np.ndarray, waypoints: list[WaypointSpec], kin: PandaKinematics, *,
                    velocity_scale: float = 0.5, acceleration_scale: float = 0.5,
                    sample_dt_s: float = 0.01) -> TrajectoryPlan:
    """IK waypoints -> dense joint path -> toppra timing under the scaled Panda limits."""
    path, index = resolve_path(q_start, waypoints, kin)
    plan = time_parameterise(path, index, velocity_scale * kin.velocity_limits,
                             acceleration_scale * kin.acceleration_limits, sample_dt_s,
                             [w.label for w in waypoints])
    if np.any(plan.q < kin.lower - 1e-3) or np.any(plan.q > kin.upper + 1e-3):
        raise PlannerInputError(ErrorCode.JOINT_LIMITS, "the interpolated path leaves the joint limits")
    np.clip(plan.q, kin.lower, kin.upper, out=plan.q)  # spline overshoot of at most 1 mrad
    return plan
