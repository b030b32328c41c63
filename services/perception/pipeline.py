"""The perception stage as one function: frame + query -> :class:`SegmentReply` (no bus involved)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import numpy as np

from services.perception.cloud import (
    downsample_indices,
    estimate_normals,
    plane_to_world,
    principal_axes,
    resting_axes,
)
from services.perception.crops import encode_png, region_crop
from services.perception.errors import PerceptionError
from services.perception.frames import fill_depth_holes, view_frame
from services.perception.regions import assign_regions, build_regions
from services.perception.segmenters import Query, Segmenter
from services.perception.segmenters.mask import rows_in_mask
from services.perception.settings import PerceptionSettings
from services.perception.side_parts import side_parts
from shared.errors import ErrorCode
from shared.scene import transform_points
from shared.wire.common import Frame
from shared.wire.perception import SegmentReply, SegmentRequest


class Timings(dict[str, float]):
    """Milliseconds per named stage."""

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self[name] = (time.perf_counter() - t0) * 1e3


def mask_bbox(mask: np.ndarray) -> list[int]:
    """``[x0, y0, x1, y1]`` (exclusive end) of the true pixels of ``mask`` (H, W)."""
    rows, cols = np.nonzero(mask)
    return [int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1]


def segment_frame(frame: Frame, request: SegmentRequest, segmenter: Segmenter,
                  settings: PerceptionSettings, *, frame_source: str = "request") -> SegmentReply:
    """Segment ``request.object_name`` in ``frame`` and describe it; raises :class:`PerceptionError`."""
    timings = Timings()
    t0 = time.perf_counter()
    with timings.stage("validate_backproject"):
        view = view_frame(frame)
    with timings.stage("segment"):
        seg = segmenter.segment(view, Query(request.object_name, request.task_text))
    rows = rows_in_mask(view, seg.mask)
    if len(rows) < settings.min_object_points:
        raise PerceptionError(ErrorCode.CLOUD_TOO_SMALL,
                              f"the object has {len(rows)} valid depth pixels, at least "
                              f"{settings.min_object_points} are needed", n_points=len(rows),
                              min_points=settings.min_object_points)
    T = view.T_world_camera
    camera_world = view.camera_position_world
    with timings.stage("downsample"):
        world_all = transform_points(T, view.points_camera[rows]).astype(np.float32)
        keep = downsample_indices(world_all, request.max_points)
        points_world = world_all[keep]
    with timings.stage("normals"):
        normals = estimate_normals(points_world, camera_world)
    table_world = None if seg.plane_camera is None else plane_to_world(seg.plane_camera, T)
    with timings.stage("regions"):
        sides: list[np.ndarray] = []
        if table_world is None:
            centroid, axes, _ = principal_axes(points_world)
        else:
            up, offset = table_world[:3], -float(table_world[3])
            sides = side_parts(points_world, up, offset).side_parts
            # a vessel with parts on its side stands on the table: its slabs run along the table normal
            centroid, axes, _ = resting_axes(points_world, up, offset, upright=True if sides else None)
        colours = view.colours(rows[keep])
        cut = build_regions(points_world, normals, colours, centroid, axes, request.n_regions, sides)
    if request.with_crops:
        with timings.stage("crops"):
            axial_all = (world_all.astype(np.float64) - centroid) @ axes[0]
            slab_all = assign_regions(axial_all, cut.edges)
            object_pixels = view.pixel_index[rows]
            for region, slab in zip(cut.regions, cut.slabs, strict=True):
                pixels = (object_pixels[slab_all == slab] if slab >= 0
                          else object_pixels[keep[region.point_indices]])
                region.crop_png = encode_png(region_crop(view.rgb, pixels))
    mask = fill_depth_holes(seg.mask, view.valid)
    timings["total"] = (time.perf_counter() - t0) * 1e3
    return SegmentReply(
        segmenter=segmenter.name, object_name=request.object_name, frame_stamp_ns=frame.stamp_ns,
        frame_source=frame_source, points_camera=view.points_camera[rows[keep]], points_world=points_world,
        normals_world=normals, colours=colours, pixel_index=view.pixel_index[rows[keep]].astype(np.int32),
        principal_axis_world=axes[0], centroid_world=centroid, camera_position_world=camera_world,
        length_m=float(cut.edges[-1] - cut.edges[0]), regions=cut.regions,
        n_points_before_downsampling=len(rows), n_dropped=len(rows) - len(keep),
        table_plane_world=table_world,
        mask=mask, bbox_xyxy=mask_bbox(mask), candidates=seg.candidates,
        chosen_candidate=seg.chosen, choice_reason=seg.reason, choice_ambiguous=seg.ambiguous,
        timings_ms=dict(timings))
