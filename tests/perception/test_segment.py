"""The perception stage end to end (no bus) on rendered scenes with ground truth and a real frame."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from services.perception.cloud import back_project
from services.perception.errors import PerceptionError
from services.perception.frames import view_frame
from services.perception.pipeline import segment_frame
from services.perception.segmenters import create
from services.perception.segmenters.langsam import segmentation_from_masks
from services.perception.settings import PerceptionSettings
from shared.wire.common import Frame
from shared.wire.perception import PerceptionErrorCode, SegmentReply, SegmentRequest
from tests.perception import scenes

SETTINGS = PerceptionSettings()
DEPTH = create("depth", SETTINGS)

BLUE, RED, ORANGE = (0.15, 0.25, 0.8), (0.8, 0.15, 0.1), (0.75, 0.45, 0.1)

SINGLE = {
    "mug": lambda: ([(scenes.mug(), BLUE)], (0.45, 0.1, 0.45)),
    "box": lambda: ([(scenes.box((0.06, 0.12, 0.05), yaw_deg=20), RED)], (0.4, -0.25, 0.5)),
    "bottle": lambda: ([(scenes.cylinder(0.035, 0.22), (0.2, 0.6, 0.3))], (0.5, 0.3, 0.5)),
    "hammer": lambda: ([(scenes.hammer(yaw_deg=35), ORANGE)], (0.5, 0.05, 0.55)),
}


def _hammer_and_mug() -> scenes.Rendered:
    """Object 0 a hammer, object 1 a mug."""
    return scenes.render([(scenes.hammer(at=(0.06, 0.1), yaw_deg=30), ORANGE), (scenes.mug(at=(-0.1, -0.12)), BLUE)],
                         scenes.look_at((0.5, 0.0, 0.55)))


def _segment(frame: Frame, object_name: str, **kw: object) -> SegmentReply:
    return segment_frame(frame, SegmentRequest(object_name=object_name, **kw), DEPTH, SETTINGS)


def precision_recall(predicted: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    tp = float((predicted & truth).sum())
    return tp / max(predicted.sum(), 1), tp / max(truth.sum(), 1)


def visible_surface(rendered: scenes.Rendered, i: int = 0) -> np.ndarray:
    """(M, 3) world points of the ground-truth pixels of object ``i`` (noisy depth)."""
    frame = rendered.frame
    pixels = np.flatnonzero(rendered.object_mask(i) & (frame.depth > 0))
    cam = back_project(frame.depth, frame.K, pixels).astype(np.float64)
    return cam @ frame.T_world_camera[:3, :3].T + frame.T_world_camera[:3, 3]


@pytest.mark.parametrize("name", sorted(SINGLE))
@pytest.mark.parametrize("seed", [0, 1])
def test_single_object_mask_precision_recall(name, seed):
    objects, eye = SINGLE[name]()
    rendered = scenes.render(objects, scenes.look_at(eye), seed=seed)
    reply = _segment(rendered.frame, name)
    precision, recall = precision_recall(reply.mask, rendered.object_mask())
    assert precision >= 0.95 and recall >= 0.95, (name, precision, recall)
    assert len(reply.candidates) == 1 and reply.chosen_candidate == 0 and not reply.choice_ambiguous
    np.testing.assert_allclose(reply.table_plane_world, [0, 0, 1, 0], atol=0.01)


@pytest.mark.parametrize("name", sorted(SINGLE))
def test_regions_lie_on_the_object_in_axis_order(name):
    objects, eye = SINGLE[name]()
    rendered = scenes.render(objects, scenes.look_at(eye))
    reply = _segment(rendered.frame, name, n_regions=5)
    surface = cKDTree(visible_surface(rendered))
    lo, hi = rendered.vertices[0].min(axis=0) - 0.01, rendered.vertices[0].max(axis=0) + 0.01
    axis = reply.principal_axis_world
    along = [float((r.centre_world - reply.centroid_world) @ axis) for r in reply.regions]
    assert len(reply.regions) >= 4
    assert along == sorted(along)
    for r in reply.regions:
        assert np.all(r.centre_world >= lo) and np.all(r.centre_world <= hi), (r.index, r.centre_world)
        assert surface.query(r.centre_world)[0] < 0.025, r.description
        assert r.axial_start_m <= along[r.index] <= r.axial_end_m
        assert r.crop_png.startswith(b"\x89PNG") and r.description.startswith(f"region {r.index + 1} of")
    assert abs(np.linalg.norm(axis) - 1) < 1e-9
    assert abs(reply.length_m - (reply.regions[-1].axial_end_m - reply.regions[0].axial_start_m)) < 1e-6


def test_cloud_is_bounded_oriented_and_consistent():
    objects, eye = SINGLE["hammer"]()
    rendered = scenes.render(objects, scenes.look_at(eye))
    reply = _segment(rendered.frame, "hammer", max_points=800)
    n = len(reply.points_world)
    assert n <= 800 and reply.n_dropped == reply.n_points_before_downsampling - n > 0
    assert reply.points_camera.shape == reply.normals_world.shape == reply.colours.shape == (n, 3)
    to_camera = reply.camera_position_world - reply.points_world
    assert np.all(np.einsum("ni,ni->n", reply.normals_world, to_camera) > 0)
    np.testing.assert_allclose(np.linalg.norm(reply.normals_world, axis=1), 1, atol=1e-5)
    T = rendered.frame.T_world_camera
    np.testing.assert_allclose(reply.points_camera @ T[:3, :3].T + T[:3, 3], reply.points_world, atol=1e-5)
    assert reply.mask.reshape(-1)[reply.pixel_index].all()
    assert sorted(np.concatenate([r.point_indices for r in reply.regions])) == list(range(n))
    assert set(reply.timings_ms) >= {"segment", "normals", "regions", "crops", "total"}


def test_several_objects_chosen_by_the_query():
    rendered = _hammer_and_mug()
    for name, index in [("hammer", 0), ("mug", 1), ("blue cup", 1)]:
        reply = _segment(rendered.frame, name)
        precision, recall = precision_recall(reply.mask, rendered.object_mask(index))
        assert precision >= 0.95 and recall >= 0.9, (name, precision, recall)
        assert len(reply.candidates) == 2 and sum(c.chosen for c in reply.candidates) == 1
        assert reply.candidates[reply.chosen_candidate].chosen and not reply.choice_ambiguous
        assert "2 candidates" in reply.choice_reason
    unknown = _segment(rendered.frame, "gizmo")
    assert unknown.choice_ambiguous and "largest" in unknown.choice_reason


def test_given_mask_is_used_as_is():
    objects, eye = SINGLE["box"]()
    rendered = scenes.render(objects, scenes.look_at(eye))
    truth = rendered.object_mask()
    frame = rendered.frame.model_copy(update={"mask": truth})
    reply = segment_frame(frame, SegmentRequest(object_name="box"), create("mask", SETTINGS), SETTINGS)
    assert reply.segmenter == "mask"
    # every true pixel with depth, and the dropped pixels it encloses
    assert precision_recall(reply.mask, truth)[0] == 1.0
    assert precision_recall(reply.mask, truth & (frame.depth > 0))[1] == 1.0
    np.testing.assert_allclose(reply.table_plane_world, [0, 0, 1, 0], atol=0.01)


def test_real_realsense_mug_frame(shared_data):
    with np.load(shared_data / "real_frames" / "graspgpt_mug_1.npz") as scene:
        frame = Frame(rgb=scene["rgb"], depth=scene["depth"], K=scene["K"], T_world_camera=scene["T_world_camera"])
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


def test_detector_masks_are_cleaned_and_the_most_confident_wins():
    """The LangSAM adapter's mask handling, on ground-truth masks grown onto the table (bleed)."""
    rendered = _hammer_and_mug()
    view = view_frame(rendered.frame)
    bled = np.stack([ndimage.binary_dilation(rendered.object_mask(i), iterations=5) for i in (0, 1)])
    seg = segmentation_from_masks(view, bled, np.array([0.4, 0.8]), SETTINGS, "test")
    assert seg.chosen == 1 and [c.chosen for c in seg.candidates] == [False, True] and not seg.ambiguous
    precision, recall = precision_recall(seg.mask, rendered.object_mask(1))
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)
    assert precision_recall(bled[1], rendered.object_mask(1))[0] < 0.9  # the bleed was real
    with pytest.raises(PerceptionError) as err:
        segmentation_from_masks(view, np.zeros((0, *view.shape), bool), np.zeros(0), SETTINGS, "test")
    assert err.value.code == PerceptionErrorCode.NO_OBJECT
