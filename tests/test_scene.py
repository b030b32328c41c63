"""The scene file format: round trip, refusal of bad files, back-projection, wire frames."""

from __future__ import annotations

import numpy as np
import pytest

from shared.scene import (
    Scene,
    SceneError,
    SceneObject,
    depth_to_points,
    frame_to_scene,
    load_scene,
    project_points,
    save_scene,
    scene_to_frame,
)

K = np.array([[500.0, 0, 32], [0, 500.0, 24], [0, 0, 1]])


def _arrays(h: int = 48, w: int = 64) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    depth = np.full((h, w), 0.8, np.float32)
    depth[:4] = 0.0
    depth[4:6] = np.nan
    return {"rgb": rng.integers(0, 255, (h, w, 3), dtype=np.uint8), "depth": depth, "K": K}


def _write(tmp_path, **arrays):
    path = tmp_path / "s.npz"
    np.savez(path, **arrays)
    return path


def test_round_trip_with_ground_truth(tmp_path):
    a = _arrays()
    T = np.eye(4)
    T[:3, 3] = [0.5, 0, 0.9]
    ids = np.zeros((48, 64), np.int32)
    ids[10:20, 10:20] = 1
    parts = np.where(ids > 0, 1, -1).astype(np.int32)
    obj = SceneObject("mug-0", "mug", ("body", "handle"), T)
    scene = Scene(**a, T_world_camera=T, mask=ids > 0, instance_ids=ids, part_ids=parts, objects=[obj],
                  meta={"table_height_m": 0.0})
    path = save_scene(tmp_path / "scene", scene)
    assert path.suffix == ".npz"
    back = load_scene(path)
    np.testing.assert_array_equal(back.rgb, scene.rgb)
    np.testing.assert_array_equal(back.depth, scene.depth)
    np.testing.assert_array_equal(back.T_world_camera, T)
    np.testing.assert_array_equal(back.part_ids, parts)
    assert back.objects[0].part_names == ("body", "handle")
    np.testing.assert_array_equal(back.objects[0].T_world_object, T)
    assert back.meta == {"table_height_m": 0.0}


def test_minimal_file_gets_identity_pose(tmp_path):
    scene = load_scene(_write(tmp_path, **_arrays()))
    np.testing.assert_array_equal(scene.T_world_camera, np.eye(4))
    assert scene.mask is None and scene.objects == []
    assert scene.valid_depth().sum() == 42 * 64


@pytest.mark.parametrize(("change", "message"), [
    ({"rgb": np.zeros((48, 64, 3), np.float32)}, "rgb must be uint8"),
    ({"depth": np.full((48, 64), 800, np.uint16)}, "depth must be float32"),
    ({"depth": np.full((40, 64), 0.8, np.float32)}, "does not match depth"),
    ({"rgb": np.zeros((48, 64), np.uint8)}, r"rgb must have shape \(H, W, 3\)"),
    ({"depth": np.zeros((48, 64), np.float32)}, "no valid pixel"),
    ({"depth": np.full((48, 64), np.nan, np.float32)}, "no valid pixel"),
    ({"depth": np.full((48, 64), -1.0, np.float32)}, "negative"),
    ({"depth": np.full((48, 64), np.inf, np.float32)}, "infinite"),
    ({"K": np.where(np.eye(3) > 0, np.nan, K)}, "K has NaN"),
    ({"K": np.eye(2)}, r"K must be \(3, 3\)"),
    ({"K": -K}, "focal lengths must be positive"),
    ({"T_world_camera": np.diag([2.0, 1, 1, 1])}, "not rigid"),
    ({"T_world_camera": np.diag([-1.0, 1, 1, 1])}, "not rigid"),
    ({"T_world_camera": np.eye(3)}, r"must be \(4, 4\)"),
    ({"mask": np.ones((48, 64), np.uint8)}, "mask must be bool"),
])
def test_bad_files_are_refused_with_a_clear_message(tmp_path, change, message):
    arrays = {**_arrays(), **change}
    with pytest.raises(SceneError, match=message):
        load_scene(_write(tmp_path, **arrays))


def test_missing_keys_and_garbage(tmp_path):
    a = _arrays()
    del a["K"]
    with pytest.raises(SceneError, match="missing key"):
        load_scene(_write(tmp_path, **a))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(SceneError, match="not a readable"):
        load_scene(junk)
    with pytest.raises(SceneError, match="no such scene file"):
        load_scene(tmp_path / "absent.npz")


def test_object_arrays_are_not_unpickled(tmp_path):
    a = _arrays()
    a["mask"] = np.array([object()] * 4, dtype=object)
    with pytest.raises(SceneError):
        load_scene(_write(tmp_path, **a))


def test_back_projection_known_answer():
    depth = np.zeros((48, 64), np.float32)
    depth[24, 32] = 1.0  # principal point -> on the optical axis
    depth[24, 42] = 2.0  # 10 px right at 2 m -> x = 10 * 2 / 500
    pts = depth_to_points(depth, K)
    np.testing.assert_allclose(pts, [[0, 0, 1.0], [0.04, 0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(project_points(pts, K), [[32, 24], [42, 24]])


def test_back_projection_with_skew_inverts_the_projection():
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.3, 3.0, (48, 64)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = 0.0  # no return
    skewed = K.copy()
    skewed[0, 1] = 4.0
    v, u = np.nonzero(depth)
    pts = depth_to_points(depth, skewed)
    assert pts.dtype == np.float64 and pts.shape == (len(v), 3)
    np.testing.assert_allclose(project_points(pts, skewed), np.stack([u, v], axis=1), atol=1e-9)
    np.testing.assert_allclose(pts[:, 2], depth[v, u], rtol=1e-7)


def test_points_world_uses_the_camera_pose():
    a = _arrays()
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera looking straight down
    T[:3, 3] = [0.0, 0.0, 1.0]
    scene = Scene(**a, T_world_camera=T)
    pts = scene.points_world()
    np.testing.assert_allclose(pts[:, 2], 1.0 - 0.8, atol=1e-6)


def test_frame_round_trip():
    scene = Scene(**_arrays(), mask=np.ones((48, 64), bool))
    frame = scene_to_frame(scene, stamp_ns=5)
    assert frame.stamp_ns == 5
    back = frame_to_scene(frame)
    np.testing.assert_array_equal(back.depth, scene.depth)
    np.testing.assert_array_equal(back.mask, scene.mask)


def test_real_frame_loads(shared_data):
    scene = load_scene(shared_data / "real_frames" / "graspgpt_mug_1.npz")
    assert scene.shape == (480, 640)
    assert 0.9 < scene.valid_depth().mean() < 1.0
