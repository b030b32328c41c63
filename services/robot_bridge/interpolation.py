"""How the arm moves between a trajectory's samples: one function, used by the driver that follows a
trajectory and by the safety gate that checks it, so the two cannot disagree.

Cubic Hermite interpolation through the samples of ``q`` and ``qd`` (``qdd`` is not used): within
segment ``i`` (``h = t_s[i+1] - t_s[i]``, ``s = (t - t_s[i]) / h``) the position is
``a0 + a1 s + a2 s^2 + a3 s^3`` with ``a0 = q_i``, ``a1 = h qd_i``, ``a2 = 3 dq - h (2 qd_i + qd_{i+1})``,
``a3 = -2 dq + h (qd_i + qd_{i+1})``, ``dq = q_{i+1} - q_i``. Positions and velocities are continuous;
accelerations are linear within a segment and jump at the samples.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Interpolation(Protocol):
    """``(t_s (N,), q (N, J), qd (N, J), t (M,)) -> (q, qd, qdd)``, each (M, J)."""

    def __call__(self, t_s: np.ndarray, q: np.ndarray, qd: np.ndarray,
                 t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


def cubic_hermite(t_s: np.ndarray, q: np.ndarray, qd: np.ndarray,
                  t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration (M, J) of the cubic Hermite through ``t_s`` (N,), ``q``/``qd``
    (N, J) at the times ``t`` (M,), clamped to ``[t_s[0], t_s[-1]]``. At a sample the segment that
    starts there is used (the last sample ends the last segment)."""
    t = np.clip(np.asarray(t, dtype=np.float64), t_s[0], t_s[-1])
    i = np.clip(np.searchsorted(t_s, t, side="right") - 1, 0, len(t_s) - 2)
    h = (t_s[i + 1] - t_s[i])[:, None]
    s = ((t - t_s[i])[:, None]) / h
    dq = q[i + 1] - q[i]
    a1 = h * qd[i]
    a2 = 3 * dq - h * (2 * qd[i] + qd[i + 1])
    a3 = -2 * dq + h * (qd[i] + qd[i + 1])
    pos = q[i] + s * (a1 + s * (a2 + s * a3))
    vel = (a1 + s * (2 * a2 + 3 * s * a3)) / h
    acc = (2 * a2 + 6 * s * a3) / h**2
    return pos, vel, acc
