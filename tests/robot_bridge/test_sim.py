"""The sim drivers: forward kinematics, trajectory following, gripper, person, camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.robot_bridge.drivers.sim import SceneCamera, SimArm, SimGripper, panda_tcp_pose
from services.robot_bridge.interpolation import cubic_hermite
from shared.robot import PANDA_READY_Q
from shared.scene import SceneError
from tests.robot_bridge.scripted import Q_PERSON, min_jerk


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_fk_known_answers() -> None:
    # Franka's documented TCP positions: zero configuration and the "ready" pose
    assert np.allclose(panda_tcp_pose(np.zeros(7))[:3, 3], [0.088, 0.0, 0.8226], atol=1e-4)
    T = panda_tcp_pose(PANDA_READY_Q)
    assert np.allclose(T[:3, 3], [0.3069, 0.0, 0.4869], atol=1e-4)
    assert np.allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-6)  # pointing down


def test_fk_matches_the_panda_urdf() -> None:
    pin = pytest.importorskip("pinocchio")
    # cmeel.prefix/lib/python3.X/site-packages/pinocchio/__init__.py -> cmeel.prefix/share/...
    urdf = Path(pin.__file__).parents[4] / "share/example-robot-data/robots/panda_description/urdf/panda.urdf"
    if not urdf.is_file():
        pytest.skip(f"example-robot-data's panda.urdf not found at {urdf}")
    full = pin.buildModelFromUrdf(str(urdf))
    fingers = [full.getJointId(f"panda_finger_joint{i}") for i in (1, 2)]
    model = pin.buildReducedModel(full, fingers, pin.neutral(full))
    data = model.createData()
    tcp = model.getFrameId("panda_hand_tcp")
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        pin.framesForwardKinematics(model, data, q)
        assert np.allclose(panda_tcp_pose(q), data.oMf[tcp].homogeneous, atol=1e-6)


def test_the_interpolation_reproduces_the_samples_and_a_cubic() -> None:
    t = np.array([0.0, 1.0, 2.5])
    f = lambda x: x**3 - 2 * x  # noqa: E731  (a cubic is reproduced exactly)
    df = lambda x: 3 * x**2 - 2  # noqa: E731
    ddf = lambda x: 6 * x  # noqa: E731
    q, qd = np.stack([f(t), -f(t)], 1), np.stack([df(t), -df(t)], 1)
    x = np.array([0.0, 0.3, 1.0, 1.7, 2.5])
    pos, vel, acc = cubic_hermite(t, q, qd, x)
    assert pos.shape == vel.shape == acc.shape == (5, 2)
    assert np.allclose(pos[:, 0], f(x)) and np.allclose(vel[:, 0], df(x)) and np.allclose(acc[:, 0], ddf(x))
    assert np.allclose(pos[:, 1], -f(x))
    pos, _, _ = cubic_hermite(t, q, qd, np.array([-1.0, 5.0]))  # clamped to the ends
    assert np.allclose(pos[:, 0], [f(0.0), f(2.5)])


def test_the_interpolation_is_the_issue_s_overshoot() -> None:
    # issue 16: equal ends, qd +2.1 then -2.1 over 8 s: the path peaks h qd / 4 = 4.2 rad past the samples
    t, q = np.array([0.0, 8.0]), np.zeros((2, 1))
    pos, _, _ = cubic_hermite(t, q, np.array([[2.1], [-2.1]]), np.linspace(0, 8, 801))
    assert pos.max() == pytest.approx(4.2)


def test_the_arm_follows_the_trajectory_in_time_and_stops_at_its_deadline() -> None:
    clock = FakeClock()
    arm = SimArm(clock=clock)
    traj = min_jerk(PANDA_READY_Q, Q_PERSON, 1.0)
    arm.execute(traj, hold_until_s=10.0)
    clock.t = traj.t_s[-1] / 2
    mid = arm.state()
    assert mid.motion == "moving" and np.allclose(mid.q, (PANDA_READY_Q + Q_PERSON) / 2)  # min-jerk is symmetric
    clock.t = 20.0
    assert arm.state().motion == "finished" and np.allclose(arm.state().q, Q_PERSON)
    back = min_jerk(Q_PERSON, PANDA_READY_Q, 1.0)
    arm.execute(back, hold_until_s=20.3)
    clock.t = 25.0
    state = arm.state()
    assert state.motion == "stopped" and state.stop_reason == "keepalive deadline passed"
    assert np.allclose(state.q, cubic_hermite(back.t_s, back.q, back.qd, np.array([0.3]))[0][0])  # at the deadline


def test_the_gripper_moves_at_its_speed_and_can_be_scripted_to_miss() -> None:
    clock = FakeClock()
    gripper = SimGripper(speed_m_s=0.1, miss_grasps=1, clock=clock)
    gripper.grasp(0.03)
    clock.t = 0.4
    assert gripper.state().moving
    clock.t = 1.0
    assert gripper.state() == type(gripper.state())(0.0, False, False)  # missed: closed on nothing
    gripper.move(0.05)
    clock.t = 2.0
    gripper.grasp(0.03)
    clock.t = 3.0
    assert gripper.state().holding and gripper.state().width_m == pytest.approx(0.03)


def test_the_camera_serves_scene_files(tmp_path) -> None:
    path = tmp_path / "scene.npz"
    K = np.array([[500.0, 0, 2.5], [0, 500.0, 2.0], [0, 0, 1]])
    np.savez(path, rgb=np.zeros((4, 5, 3), np.uint8), depth=np.ones((4, 5), np.float32), K=K,
             T_world_camera=np.eye(4))
    frame = SceneCamera(str(path)).capture()
    assert frame.rgb.shape == (4, 5, 3) and frame.camera == "sim" and np.allclose(frame.K, K)
    np.savez(tmp_path / "bad.npz", rgb=np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(SceneError, match="missing"):
        SceneCamera().capture(str(tmp_path / "bad.npz"))
    with pytest.raises(SceneError, match="no scene"):
        SceneCamera().capture()
