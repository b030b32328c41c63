"""A simulated reaching hand: where the person's palm is while they reach for the object.

Minimum-jerk reach (Flash & Hogan 1985) from a start to a first target over ``duration_s``, and a
late change of mind superposed on it (Flash & Henis 1991: a second minimum-jerk submovement from
the first target to the second, starting at ``change_at_s``), so the hand ends at the second target
and is still once both submovements are over. Observations carry Gaussian noise (seeded). The palm
faces along the reach, toward the robot (its outward normal points from the palm toward where the
object comes from).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def min_jerk(s: np.ndarray | float) -> np.ndarray:
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 of ``s`` clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


@dataclass(frozen=True)
class Reach:
    """A reach: ``start``, ``first`` and ``second`` targets (3,) m; durations and the change time, s
    from the start of the reach; ``noise_m`` the standard deviation of each observed coordinate."""

    start: np.ndarray
    first: np.ndarray
    second: np.ndarray
    duration_s: float = 1.2
    change_at_s: float = 0.8
    second_duration_s: float = 0.7
    noise_m: float = 0.003
    #: How far the palm is turned up from facing level along the reach, deg (a receiving hand).
    palm_up_deg: float = 0.0

    @property
    def end_s(self) -> float:
        """When the hand comes to rest (both submovements over)."""
        return max(self.duration_s, self.change_at_s + self.second_duration_s)

    def position(self, t_s: float) -> np.ndarray:
        """The true palm centre (3,) ``t_s`` after the reach began."""
        p = self.start + min_jerk(t_s / self.duration_s) * (self.first - self.start)
        return p + min_jerk((t_s - self.change_at_s) / self.second_duration_s) * (self.second - self.first)

    def palm_normal(self) -> np.ndarray:
        """The palm's outward normal (3,): along the reach (the palm faces where it reaches), turned up
        by ``palm_up_deg``."""
        n = self.second - self.start
        n[2] = 0.0
        n /= max(float(np.linalg.norm(n)), 1e-9)
        a = np.radians(self.palm_up_deg)
        return np.cos(a) * n + np.sin(a) * np.array([0.0, 0.0, 1.0])

    def observe(self, t_s: float, rng: np.random.Generator) -> np.ndarray:
        """A noisy observation of the palm centre at ``t_s``."""
        return self.position(t_s) + rng.normal(0.0, self.noise_m, 3)


def random_reach(rng: np.random.Generator, centre: np.ndarray, *, spread_m: float = 0.08,
                 change_m: tuple[float, float] = (0.04, 0.12),
                 person_axis: tuple[float, float, float] = (1.0, 0.0, 0.0),
                 start_back_m: float = 0.35, noise_m: float = 0.003,
                 palm_up_deg: tuple[float, float] = (0.0, 0.0)) -> Reach:
    """A reach toward a point within ``spread_m`` of ``centre`` (3,), starting ``start_back_m`` back
    along ``person_axis`` (from the robot toward the person) and lower, changing its mind late by a
    distance drawn from ``change_m`` in a random direction (mostly sideways and vertical), the palm
    turned up by an angle drawn from ``palm_up_deg``."""
    first = centre + rng.uniform(-spread_m, spread_m, 3) * np.array([0.5, 1.0, 0.6])
    direction = rng.normal(size=3) * np.array([0.4, 1.0, 0.7])
    second = first + rng.uniform(*change_m) * direction / np.linalg.norm(direction)
    axis = np.asarray(person_axis, dtype=np.float64)
    start = first + start_back_m * axis / np.linalg.norm(axis) + np.array([0.0, 0.0, -0.2])
    duration = rng.uniform(0.9, 1.4)
    return Reach(start=start, first=first, second=second, duration_s=duration,
                 change_at_s=duration * rng.uniform(0.55, 0.8), second_duration_s=rng.uniform(0.5, 0.8),
                 noise_m=noise_m, palm_up_deg=float(rng.uniform(*palm_up_deg)))
