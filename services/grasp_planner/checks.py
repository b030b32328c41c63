"""Input checks of the planner's pure functions; each failure is a :class:`PlannerInputError` with a code
of :class:`shared.errors.ErrorCode` (the bus answers it as a coded error)."""

from __future__ import annotations

import numpy as np

from shared.errors import CodedError, ErrorCode


class PlannerInputError(CodedError, ValueError):
    """Bad input to the planner: ``code`` (an :class:`ErrorCode`), ``message``, ``details``."""


def check_cloud(points: np.ndarray, normals: np.ndarray, *per_point: tuple[str, np.ndarray | None],
                min_points: int = 10) -> np.ndarray:
    """Same length for ``points`` (N, 3), ``normals`` (N, 3) and each named per-point array; at least
    ``min_points``; normals non-zero. Returns the unit normals (N, 3) float64."""
    n = len(points)
    lengths = {"points": n, "normals": len(normals)} | {name: len(a) for name, a in per_point if a is not None}
    if len(set(lengths.values())) > 1:
        raise PlannerInputError(ErrorCode.LENGTH_MISMATCH, f"per-point arrays differ in length: {lengths}",
                                {"lengths": lengths})
    if n < min_points:
        raise PlannerInputError(ErrorCode.CLOUD_TOO_SMALL, f"{n} points, at least {min_points} needed",
                                {"points": n, "min_points": min_points})
    length = np.linalg.norm(normals, axis=1)
    if np.any(length < 1e-6):
        bad = int(np.sum(length < 1e-6))
        raise PlannerInputError(ErrorCode.ZERO_VECTOR, f"{bad} normals are zero", {"zero_normals": bad})
    return np.asarray(normals, dtype=float) / length[:, None]


def check_pose(T: np.ndarray, name: str, tol: float = 1e-3) -> np.ndarray:
    """A rigid (4, 4) transform: orthonormal rotation with det +1 and last row 0 0 0 1."""
    T = np.asarray(T, dtype=float)
    R = T[:3, :3]
    ortho_err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    det = float(np.linalg.det(R))
    if ortho_err > tol or abs(det - 1.0) > tol or not np.allclose(T[3], [0, 0, 0, 1], atol=tol):
        raise PlannerInputError(ErrorCode.INVALID_POSE,
                                f"{name} is not a rigid transform (|R^T R - I| = {ortho_err:.3g}, det = {det:.3g})",
                                {"field": name, "orthonormality_error": ortho_err, "det": det})
    return T


def check_direction(v: np.ndarray, name: str) -> np.ndarray:
    """A non-zero (3,) vector -> its unit vector."""
    length = float(np.linalg.norm(v))
    if length < 1e-9:
        raise PlannerInputError(ErrorCode.ZERO_VECTOR, f"{name} has no direction (zero length)",
                                {"field": name})
    return np.asarray(v, dtype=float) / length


def check_width(width_m: float, max_width_m: float, name: str = "gripper_width_m") -> float:
    """An opening in [0, ``max_width_m``]."""
    if not 0.0 <= width_m <= max_width_m:
        raise PlannerInputError(ErrorCode.WIDTH_OUT_OF_RANGE,
                                f"{name} = {width_m:g} m is outside [0, {max_width_m:g}] m",
                                {"field": name, "value": width_m, "max": max_width_m})
    return float(width_m)


def check_joints(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, name: str, tol: float = 1e-6) -> np.ndarray:
    """A (7,) configuration within the joint limits."""
    q = np.asarray(q, dtype=float)
    out = np.nonzero((q < lower - tol) | (q > upper + tol))[0]
    if len(out):
        raise PlannerInputError(ErrorCode.JOINT_LIMITS,
                                f"{name}: joints {[int(j) + 1 for j in out]} are outside their limits",
                                {"field": name, "joints": [int(j) + 1 for j in out]})
    return q
