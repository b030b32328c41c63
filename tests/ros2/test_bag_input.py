"""rosbag2 input: bags written by rosbags (sqlite3 and MCAP) read back as the scene they were made of."""

from __future__ import annotations

import numpy as np
import pytest

from database.scenes import bundled_scene
from shared.rosbag_input import BagError, BagTopics, read_bag_scene
from shared.scene import load_scene
from tests.ros2.camera import write_bag


@pytest.fixture(scope="module")
def scenes():
    return load_scene(bundled_scene("hammer_table")[0]), load_scene(bundled_scene("mug_table")[0])


@pytest.fixture(scope="module", params=["sqlite3", "mcap"])
def bag(request, scenes, tmp_path_factory):
    hammer, mug = scenes
    depth = "32FC1" if request.param == "sqlite3" else "16UC1"
    path = write_bag(tmp_path_factory.mktemp("bags") / f"bag_{request.param}", [(0.0, hammer), (0.5, mug),
                                                                                  (1.0, hammer)],
                     storage=request.param, depth_encoding=depth)
    return path, depth


def test_the_frame_nearest_the_time_comes_back_as_the_scene(bag, scenes):
    path, depth_encoding = bag
    hammer, mug = scenes
    scene = read_bag_scene(path, at_s=0.4)
    assert scene.meta["t_from_start_s"] == 0.5 and scene.meta["camera_frame"] == "camera_color_optical_frame"
    np.testing.assert_array_equal(scene.rgb, mug.rgb)
    np.testing.assert_array_equal(scene.K, mug.K)
    np.testing.assert_allclose(scene.T_world_camera, mug.T_world_camera, atol=1e-9)
    expected = np.nan_to_num(mug.depth, nan=0.0)
    if depth_encoding == "32FC1":
        np.testing.assert_array_equal(scene.depth, expected)
    else:  # millimetres: within half a millimetre
        assert np.abs(scene.depth - expected).max() <= 0.0005 + 1e-6
    np.testing.assert_array_equal(read_bag_scene(path, at_s=0.0).rgb, hammer.rgb)


def test_a_single_storage_file_is_read_through_its_bag_directory(bag, scenes):
    path, _ = bag
    storage = next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    np.testing.assert_array_equal(read_bag_scene(storage, at_s=0.5).rgb, scenes[1].rgb)


def test_missing_topics_frames_and_bags_are_named(bag, tmp_path):
    path, _ = bag
    with pytest.raises(BagError, match="no topic /rgb; the bag has /camera/camera"):
        read_bag_scene(path, BagTopics(rgb="/rgb"))
    with pytest.raises(BagError, match="no transform from camera_color_optical_frame to base_link"):
        read_bag_scene(path, base_frame="base_link")
    with pytest.raises(BagError, match="no such bag"):
        read_bag_scene(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match=r"no metadata\.yaml"):
        read_bag_scene(tmp_path / "empty")


def test_scenes_import_writes_a_scene_file(bag, scenes, tmp_path):
    from cli.main import main

    path, _ = bag
    out = tmp_path / "imported.npz"
    assert main(["scenes", "import", "--bag", str(path), "--at", "0.5", "--out", str(out)]) == 0
    np.testing.assert_array_equal(load_scene(out).rgb, scenes[1].rgb)
    assert main(["scenes", "import", "--bag", str(path), "--rgb-topic", "/none", "--out", str(out)]) == 2
