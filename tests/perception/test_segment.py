"""The perception stage end to end (no bus) on rendered scenes with ground truth and a real frame."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import ConvexHull, cKDTree

from services.perception.errors import PerceptionError
from services.perception.frames import view_frame
from services.perception.pipeline import segment_frame
from services.perception.segmenters import create
from services.perception.segmenters.langsam import segmentation_from_masks
from services.perception.settings import PerceptionSettings
from shared.errors import ErrorCode
from shared.scene import load_scene
from shared.wire.common import Frame
from shared.wire.perception import SegmentReply, SegmentRequest
from tests.perception import scenes

SETTINGS = PerceptionSettings()
DEPTH = create("depth", SETTINGS)

#: Single-object scenes: round, long with a head, long and thin, small and thin.
SINGLE_CLASSES = ["mug", "hammer", "knife", "spoon"]
#: Three objects apart on the table (this seed places them >= 3 cm from each other).
SEVERAL_CLASSES, SEVERAL_SEED = ("mug", "hammer", "knife"), 4


def _segment(frame: Frame, object_name: str, **kw: object) -> SegmentReply:
    return segment_frame(frame, SegmentRequest(object_name=object_name, **kw), DEPTH, SETTINGS)


def precision_recall(predicted: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    tp = float((predicted & truth).sum())
    return tp / max(predicted.sum(), 1), tp / max(truth.sum(), 1)


@pytest.fixture(scope="module")
def several():
    s = scenes.scene(SEVERAL_CLASSES, SEVERAL_SEED)
    meshes = [scenes.mesh(c) for c in SEVERAL_CLASSES]
    vertices = [scenes.object_vertices_world(s, meshes, i) for i in range(3)]
    gap_m = min(cKDTree(vertices[i]).query(vertices[j])[0].min() for i in range(3) for j in range(i + 1, 3))
    assert gap_m > 0.03, f"the renderer placed the objects {gap_m:.3f} m apart; pick another seed"
    return s


@pytest.mark.parametrize("object_class", SINGLE_CLASSES)
def test_single_object_mask_precision_recall(object_class):
    s = scenes.scene((object_class,), 0)
    reply = _segment(scenes.frame(s), object_class)
    precision, recall = precision_recall(reply.mask, scenes.object_mask(s))
    assert precision >= 0.95 and recall >= 0.95, (object_class, precision, recall)
    assert len(reply.candidates) == 1 and reply.chosen_candidate == 0 and not reply.choice_ambiguous
    np.testing.assert_allclose(reply.table_plane_world, [0, 0, 1, 0], atol=0.01)


@pytest.mark.parametrize("object_class", SINGLE_CLASSES)
def test_regions_lie_on_the_object_in_axis_order(object_class):
    s = scenes.scene((object_class,), 0)
    reply = _segment(scenes.frame(s), object_class, n_regions=5)
    surface = scenes.object_vertices_world(s, [scenes.mesh(object_class)])
    hull, tree = ConvexHull(surface), cKDTree(surface)
    axis = reply.principal_axis_world
    along = [float((r.centre_world - reply.centroid_world) @ axis) for r in reply.regions]
    slabs = [r for r in reply.regions if not r.side]  # the parts on the body's side come after them
    assert len(slabs) >= 4 and all(r.side for r in reply.regions[len(slabs):])
    assert along[:len(slabs)] == sorted(along[:len(slabs)])
    for r in reply.regions:
        # on the object: inside its hull (a mug's slab centre is in its hollow), or within 1 cm of
        # its surface (the centre of a thin blade's noisy points)
        inside = np.all(hull.equations @ np.append(r.centre_world, 1.0) <= 0)
        assert inside or tree.query(r.centre_world)[0] < 0.01, r.description
        assert r.axial_start_m <= along[r.index] <= r.axial_end_m
        assert r.crop_png.startswith(b"\x89PNG") and r.description.startswith(f"region {r.index + 1} of")
    assert abs(np.linalg.norm(axis) - 1) < 1e-9
    assert abs(reply.length_m - (slabs[-1].axial_end_m - slabs[0].axial_start_m)) < 1e-6
    true_length_m = float(np.ptp(surface @ axis))
    assert 0.8 * true_length_m < reply.length_m < 1.1 * true_length_m


def test_cloud_is_bounded_oriented_and_consistent():
    s = scenes.scene(("hammer",), 0)
    reply = _segment(scenes.frame(s), "hammer", max_points=800)
    n = len(reply.points_world)
    assert n <= 800 and reply.n_dropped == reply.n_points_before_downsampling - n > 0
    assert reply.points_camera.shape == reply.normals_world.shape == reply.colours.shape == (n, 3)
    to_camera = reply.camera_position_world - reply.points_world
    assert np.all(np.einsum("ni,ni->n", reply.normals_world, to_camera) > 0)
    np.testing.assert_allclose(np.linalg.norm(reply.normals_world, axis=1), 1, atol=1e-5)
    T = s.T_world_camera
    np.testing.assert_allclose(reply.points_camera @ T[:3, :3].T + T[:3, 3], reply.points_world, atol=1e-5)
    assert reply.mask.reshape(-1)[reply.pixel_index].all()
    assert sorted(np.concatenate([r.point_indices for r in reply.regions])) == list(range(n))
    assert set(reply.timings_ms) >= {"segment", "normals", "regions", "crops", "total"}


def test_several_objects_chosen_by_the_query(several):
    for index, name in enumerate(SEVERAL_CLASSES):
        reply = _segment(scenes.frame(several), name)
        precision, recall = precision_recall(reply.mask, scenes.object_mask(several, index))
        assert precision >= 0.95 and recall >= 0.95, (name, precision, recall, reply.choice_reason)
        assert len(reply.candidates) == 3 and sum(c.chosen for c in reply.candidates) == 1
        assert reply.candidates[reply.chosen_candidate].chosen and not reply.choice_ambiguous
        assert "3 candidates" in reply.choice_reason
    unknown = _segment(scenes.frame(several), "gizmo")
    assert unknown.choice_ambiguous and "largest" in unknown.choice_reason


def test_given_mask_is_used_as_is():
    s = scenes.scene(("knife",), 0)
    truth = scenes.object_mask(s)
    frame = scenes.frame(s).model_copy(update={"mask": truth})
    reply = segment_frame(frame, SegmentRequest(object_name="knife"), create("mask", SETTINGS), SETTINGS)
    assert reply.segmenter == "mask"
    # every true pixel with depth, and the dropped pixels it encloses
    assert precision_recall(reply.mask, truth)[0] == 1.0
    assert precision_recall(reply.mask, truth & (frame.depth > 0))[1] == 1.0
    np.testing.assert_allclose(reply.table_plane_world, [0, 0, 1, 0], atol=0.01)


def test_detector_masks_are_cleaned_and_the_most_confident_wins(several):
    """The LangSAM adapter's mask handling, on ground-truth masks grown onto the table (bleed)."""
    view = view_frame(scenes.frame(several))
    truth = [scenes.object_mask(several, i) for i in range(3)]
    bled = np.stack([ndimage.binary_dilation(t, iterations=5) for t in truth])
    seg = segmentation_from_masks(view, bled, np.array([0.4, 0.8, 0.5]), SETTINGS, "test")
    assert seg.chosen == 1 and [c.chosen for c in seg.candidates] == [False, True, False] and not seg.ambiguous
    precision, recall = precision_recall(seg.mask, truth[1] & view.valid)
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)
    assert precision_recall(bled[1], truth[1])[0] < 0.9  # the bleed was real
    with pytest.raises(PerceptionError) as err:
        segmentation_from_masks(view, np.zeros((0, *view.shape), bool), np.zeros(0), SETTINGS, "test")
    assert err.value.code == ErrorCode.NO_OBJECT


def test_real_realsense_mug_frame(shared_data):
    frame = scenes.frame(load_scene(shared_data / "real_frames" / "graspgpt_mug_1.npz"))
    reply = _segment(frame, "mug")
    chosen = reply.candidates[reply.chosen_candidate]
    assert 0.07 <= chosen.length_m <= 0.16 and 0.05 <= chosen.height_m <= 0.14, chosen
    assert chosen.colour_name == "blue"
    assert 0.07 <= reply.length_m <= 0.18
    x0, y0, x1, y1 = reply.bbox_xyxy
    assert 300 < (x0 + x1) / 2 < 480 and 150 < (y0 + y1) / 2 < 300  # the mug right of the image centre
    assert reply.n_points_before_downsampling > 5000 and len(reply.points_world) <= 3000
    # it stands on the table: its lowest points are near the fitted plane, its top ~10 cm above it
    heights = reply.points_world.astype(np.float64) @ reply.table_plane_world[:3] + reply.table_plane_world[3]
    assert np.percentile(heights, 2) < 0.015 and 0.05 < np.percentile(heights, 99) < 0.14


@pytest.mark.parametrize("levels", [None, 3, 40])
def test_colour_votes_count_what_argpartition_picks(levels):
    """``votes_among_nearest`` on rows with and without ties at the k-th place (``levels``: distances
    drawn from that many values, as flat synthetic colours give) counts the first columns among the k
    nearest exactly as argpartition's choice does."""
    from services.perception.segmenters.depth import COLOUR_VOTES, votes_among_nearest

    rng = np.random.default_rng(levels or 0)
    for _ in range(40):
        n, s = int(rng.integers(1, 300)), int(rng.integers(COLOUR_VOTES + 1, 200))
        d = (rng.random((n, s)) if levels is None else rng.integers(0, levels, (n, s))).astype(np.float32)
        n_first = int(rng.integers(0, s + 1))
        expected = (np.argpartition(d, COLOUR_VOTES, axis=1)[:, :COLOUR_VOTES] < n_first).sum(axis=1)
        np.testing.assert_array_equal(votes_among_nearest(d, COLOUR_VOTES, n_first), expected)
