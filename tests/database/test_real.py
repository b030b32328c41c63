"""Readers of the real evaluation data (skipped where ../shared/data is absent)."""

from __future__ import annotations

import numpy as np
import pytest

from database.real import DataError, data_root, load_object, load_umd, object_ids, real_frames, umd_samples
from shared.scene import load_scene

pytestmark = pytest.mark.data


def test_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="set AFT_DATA_DIR"):
        data_root(tmp_path)


def test_meshes_and_labels(shared_data):
    ids = object_ids(shared_data)
    assert len(ids) == 25 and "ycb_hammer" in ids
    assert object_ids(shared_data, "mug") == ["ycb_mug", "contactdb_mug"]
    obj = load_object("ycb_hammer", shared_data)
    assert obj.part_names == ("handle", "head") and obj.human_grasp_part == "handle"
    assert obj.vertices.shape == (5001, 3) and obj.part_labels.shape == (5001,)
    np.testing.assert_allclose((obj.vertices.max(0) + obj.vertices.min(0)) / 2, 0, atol=1e-5)
    assert np.bincount(obj.part_labels).tolist() == [2553, 2448]  # manifest part_vertex_counts
    with pytest.raises(DataError, match="no real object"):
        load_object("ycb_teapot", shared_data)


def test_umd_crops(shared_data):
    stems = umd_samples(shared_data)
    assert len(stems) == 94
    hammers = umd_samples(shared_data, "hammer")
    assert len(hammers) == 4
    s = load_umd(hammers[0], shared_data)
    assert s.rgb.dtype == np.uint8 and s.rgb.shape[2] == 3
    assert s.depth.shape == s.mask.shape == s.rgb.shape[:2]
    assert 0.5 < np.median(s.depth[s.mask & (s.depth > 0)]) < 1.5  # metres
    np.testing.assert_array_equal(s.mask, s.label_rank.any(-1))
    assert s.grasp.any() and not (s.grasp & ~s.mask).any()


def test_real_frame(shared_data):
    frames = real_frames(shared_data)
    assert [f.name for f in frames] == ["graspgpt_mug_1.npz"]
    assert load_scene(frames[0]).shape == (480, 640)
