"""Short smooth segments for servoing: from the arm's current state (position, velocity,
acceleration) to rest at a goal, within velocity, acceleration and jerk bounds.

Each segment is a quintic per joint, ``q(0) = q0, qd(0) = qd0, qdd(0) = qdd0, q(T) = q1, qd(T) =
qdd(T) = 0``, with the shortest duration ``T`` (searched upward from a lower bound, at most
``max_tries`` times) whose velocity, acceleration and jerk stay within the given fractions of the
limits. A segment ends at rest, so a stream of them that stops coming leaves the arm still at the
last goal; the next segment replaces the current one mid-way, starting from its state, so the
executed path stays continuous in position, velocity and acceleration. The acceleration bound also
keeps ``|qdd0|`` under what the gate tolerates at entry (it models the state before a trajectory
as moving at constant velocity: a jump of ``qdd0`` reads as ``qdd0 / dt`` of jerk at 1 kHz).

Samples every ``sample_period_s``: the driver interpolates them with cubic Hermite through
``q``/``qd`` (:mod:`.interpolation`), which the gate checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.robot_bridge.safety import PANDA_LIMITS, JointLimits


@dataclass(frozen=True)
class ServoBounds:
    """Fractions of the joint limits a servo segment may use, and its sampling."""

    velocity_fraction: float = 0.5
    acceleration_fraction: float = 0.3
    jerk_fraction: float = 0.25
    #: The gate's entry tolerance for an acceleration jump, as a fraction of ``jerk_max * dt``.
    entry_fraction: float = 0.8
    control_period_s: float = 1e-3
    min_duration_s: float = 0.2
    sample_period_s: float = 0.01
    max_tries: int = 40


def _quintic(q0: np.ndarray, v0: np.ndarray, a0: np.ndarray, q1: np.ndarray, T: float) -> np.ndarray:
    """Coefficients (6, J), lowest power first, of the quintic from (q0, v0, a0) to (q1, 0, 0) in ``T`` s."""
    d = q1 - q0
    c3 = (20 * d - (12 * v0) * T - (3 * a0) * T**2) / (2 * T**3)
    c4 = (-30 * d + (16 * v0) * T + (3 * a0) * T**2) / (2 * T**4)
    c5 = (12 * d - (6 * v0) * T - a0 * T**2) / (2 * T**5)
    return np.stack([q0, v0, a0 / 2, c3, c4, c5])


def _evaluate(c: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = t[:, None]
    q = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
    qd = c[1] + t * (2 * c[2] + t * (3 * c[3] + t * (4 * c[4] + t * 5 * c[5])))
    qdd = 2 * c[2] + t * (6 * c[3] + t * (12 * c[4] + t * 20 * c[5]))
    jerk = 6 * c[3] + t * (24 * c[4] + t * 60 * c[5])
    return q, qd, qdd, jerk


def acceleration_bound(bounds: ServoBounds, limits: JointLimits = PANDA_LIMITS) -> np.ndarray:
    """(J,) rad/s^2 a segment may use: its fraction of ``qdd_max``, and no more than the gate accepts
    as a jump at entry."""
    return np.minimum(bounds.acceleration_fraction * limits.qdd_max,
                      bounds.entry_fraction * limits.jerk_max * bounds.control_period_s)


def rest_segment(q0: np.ndarray, qd0: np.ndarray, qdd0: np.ndarray, q1: np.ndarray,
                 bounds: ServoBounds = ServoBounds(), limits: JointLimits = PANDA_LIMITS
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """``(t_s (N,), q, qd, qdd (N, J))`` from the state ``q0, qd0, qdd0`` (J,) to rest at ``q1`` (J,),
    the shortest within ``bounds``; ``None`` when no duration up to the search's end fits (the start
    is already moving faster than the bounds allow)."""
    q0, qd0, qdd0, q1 = (np.asarray(a, dtype=np.float64) for a in (q0, qd0, qdd0, q1))
    vmax, amax = bounds.velocity_fraction * limits.qd_max, acceleration_bound(bounds, limits)
    jmax = bounds.jerk_fraction * limits.jerk_max
    if (np.abs(qdd0) > amax * (1 + 1e-6)).any() or (np.abs(qd0) > vmax * (1 + 1e-6)).any():
        return None
    dist = np.abs(q1 - q0)
    T = max(bounds.min_duration_s, float((1.875 * dist / vmax).max()), float(np.sqrt(5.774 * dist / amax).max()),
            float(np.cbrt(60 * dist / jmax).max()))
    for _ in range(bounds.max_tries):
        c = _quintic(q0, qd0, qdd0, q1, T)
        n = max(int(np.ceil(T / bounds.sample_period_s)), 2)
        t = np.linspace(0.0, T, n + 1)
        fine = np.linspace(0.0, T, 4 * n + 1)
        _, v, a, j = _evaluate(c, fine)
        if (np.abs(v) <= vmax).all() and (np.abs(a) <= amax).all() and (np.abs(j) <= jmax).all():
            q, qd, qdd, _ = _evaluate(c, t)
            q[-1], qd[-1], qdd[-1] = q1, 0.0, 0.0
            return t, q, qd, qdd
        T *= 1.15
    return None
