"""The person's hand as the bridge keeps it: the latest observation from the hand stream
(``aft/<robot>/robot-bridge/stream/hand``, :class:`shared.wire.bridge.HandPoint`) or from the
person driver, smoothed, with its age.

A hand point is untrusted input (anyone on the bus may publish one): it is taken only in the
bridge's base frame, finite, within ``max_range_m`` of the base and not older than the last one
taken; what it can do is bounded elsewhere (the servo permit's workspace and the gate).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.geometry import BASE_FRAME
from shared.wire.bridge import HandPoint


@dataclass(frozen=True)
class HandObservation:
    """The hand now: palm centre ``position_world`` (3,) m, unit ``palm_normal`` (3,) or ``None``, and
    ``age_s`` since it was received."""

    position_world: np.ndarray
    palm_normal: np.ndarray | None
    age_s: float


class HandTracker:
    """Keeps the latest hand; ``smoothing`` in [0, 1) is the weight of the previous estimate in an
    exponential filter (0: the raw observation)."""

    def __init__(self, smoothing: float = 0.5, max_range_m: float = 2.5, frame_id: str = BASE_FRAME) -> None:
        if not 0.0 <= smoothing < 1.0:
            raise ValueError(f"smoothing must be in [0, 1), not {smoothing}")
        self.smoothing, self.max_range_m, self.frame_id = smoothing, max_range_m, frame_id
        self._position: np.ndarray | None = None
        self._normal: np.ndarray | None = None
        self._received_s = 0.0
        self._stamp_ns = -1
        self.taken = 0
        self.refused = 0

    def take(self, point: HandPoint, now_s: float) -> str:
        """Take ``point`` received at ``now_s`` (bridge clock, s); returns ``""`` or why it was refused."""
        why = self._refusal(point)
        if why:
            self.refused += 1
            return why
        self.observe(point.position_m, point.palm_normal, now_s)
        self._stamp_ns = point.stamp_ns
        return ""

    def _refusal(self, point: HandPoint) -> str:
        if point.frame_id != self.frame_id:
            return f"hand point in frame {point.frame_id!r}; the bridge takes {self.frame_id!r}"
        if float(np.linalg.norm(point.position_m)) > self.max_range_m:
            return f"hand point {np.linalg.norm(point.position_m):.2f} m from the base (at most {self.max_range_m:g})"
        if point.stamp_ns < self._stamp_ns:
            return "hand point older than the last one taken"
        return ""

    def observe(self, position_world: np.ndarray, palm_normal: np.ndarray | None, now_s: float) -> None:
        """Take a detection from the person driver (already in the base frame)."""
        p = np.asarray(position_world, dtype=np.float64)
        n = None
        if palm_normal is not None and float(np.linalg.norm(palm_normal)) > 1e-9:
            n = np.asarray(palm_normal, dtype=np.float64) / float(np.linalg.norm(palm_normal))
        a = self.smoothing if self._position is not None else 0.0
        self._position = p if self._position is None else a * self._position + (1 - a) * p
        if n is not None and self._normal is not None:
            n = a * self._normal + (1 - a) * n
            n /= max(float(np.linalg.norm(n)), 1e-9)
        self._normal = n
        self._received_s = now_s
        self.taken += 1

    def latest(self, now_s: float) -> HandObservation | None:
        """The current estimate, or ``None`` before the first observation."""
        if self._position is None:
            return None
        return HandObservation(self._position.copy(), None if self._normal is None else self._normal.copy(),
                               max(0.0, now_s - self._received_s))
