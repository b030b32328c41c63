"""The hand tracker takes hand points only in the base frame, near the robot, in order; smooths;
reports the age."""

from __future__ import annotations

import numpy as np

from services.robot_bridge.hand import HandTracker
from shared.wire.bridge import HandPoint


def point(p: tuple[float, float, float], stamp_ns: int = 1, frame_id: str = "panda_link0",
          normal: tuple[float, float, float] | None = None) -> HandPoint:
    return HandPoint(frame_id=frame_id, position_m=np.array(p), stamp_ns=stamp_ns,
                     palm_normal=None if normal is None else np.array(normal))


def test_takes_base_frame_points_and_reports_their_age() -> None:
    tracker = HandTracker(smoothing=0.0)
    assert tracker.latest(0.0) is None
    assert tracker.take(point((0.5, 0.1, 0.4), normal=(0.0, 0.0, 2.0)), now_s=1.0) == ""
    seen = tracker.latest(1.25)
    assert seen is not None
    assert np.allclose(seen.position_world, [0.5, 0.1, 0.4]) and np.isclose(seen.age_s, 0.25)
    assert seen.palm_normal is not None and np.allclose(seen.palm_normal, [0.0, 0.0, 1.0])


def test_refuses_other_frames_far_points_and_older_stamps() -> None:
    tracker = HandTracker()
    assert "frame" in tracker.take(point((0.5, 0.0, 0.4), frame_id="camera_color_optical_frame"), 0.0)
    assert "from the base" in tracker.take(point((5.0, 0.0, 0.4)), 0.0)
    assert tracker.take(point((0.5, 0.0, 0.4), stamp_ns=10), 0.0) == ""
    assert "older" in tracker.take(point((0.6, 0.0, 0.4), stamp_ns=5), 0.1)
    assert tracker.refused == 3 and tracker.taken == 1


def test_smoothing_is_an_exponential_filter() -> None:
    tracker = HandTracker(smoothing=0.5)
    tracker.observe(np.array([0.0, 0.0, 0.0]), None, 0.0)
    tracker.observe(np.array([1.0, 0.0, 0.0]), None, 0.1)
    seen = tracker.latest(0.1)
    assert seen is not None and np.allclose(seen.position_world, [0.5, 0.0, 0.0])
