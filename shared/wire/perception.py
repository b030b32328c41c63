"""Messages of the perception service: an RGB-D frame -> the object's partial cloud and regions.

Frames are :class:`shared.wire.common.Frame` (also the message of the ``frames`` stream) and the
coarse regions :class:`shared.wire.common.Region`. Domain error codes are :class:`PerceptionErrorCode`.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

import numpy as np
from pydantic import Field

from shared.messages import Array, WireModel
from shared.wire.common import Frame, Region, Vector3

#: (N, 3) float32 rows.
Rows3 = Annotated[np.ndarray, Array("float32", (-1, 3))]


class PerceptionErrorCode(StrEnum):
    """Coded errors of ``perception/segment`` (the ``code`` of the error reply)."""

    #: No frame in the request and none received on the frame stream (retryable).
    NO_FRAME = "NO_FRAME"
    #: The latest stream frame is older than the service's ``max_frame_age_s`` (retryable).
    STALE_FRAME = "STALE_FRAME"
    #: Inconsistent frame: rgb/depth/mask sizes differ, bad intrinsics or camera pose.
    INVALID_FRAME = "INVALID_FRAME"
    #: Depth is all zero, NaN or negative (or too few valid pixels to work with).
    NO_VALID_DEPTH = "NO_VALID_DEPTH"
    #: No support plane (table) found in the depth.
    NO_SUPPORT_PLANE = "NO_SUPPORT_PLANE"
    #: Nothing stands above the support plane (or the given mask holds no valid depth).
    NO_OBJECT = "NO_OBJECT"
    #: The object's cloud has too few points for the later stages.
    CLOUD_TOO_SMALL = "CLOUD_TOO_SMALL"
    #: The ``mask`` segmenter was asked for but the frame carries no mask.
    MASK_MISSING = "MASK_MISSING"
    #: No segmenter of that name is registered.
    UNKNOWN_SEGMENTER = "UNKNOWN_SEGMENTER"
    #: The segmenter exists but cannot load here (package or weights absent).
    SEGMENTER_UNAVAILABLE = "SEGMENTER_UNAVAILABLE"
    #: No hand detector of that name (``AFT_PERCEPTION_HAND_DETECTOR``).
    UNKNOWN_HAND_DETECTOR = "UNKNOWN_HAND_DETECTOR"
    #: The hand detector cannot load here (its extra, ``hands``, is not installed).
    HAND_DETECTOR_UNAVAILABLE = "HAND_DETECTOR_UNAVAILABLE"


class SegmentRequest(WireModel):
    """Segment ``object_name`` in ``frame`` (``None``: the latest frame of the ``frames`` stream).

    ``task_text`` (optional) may carry cues such as a colour ("the red one").
    ``segmenter``: a registered segmenter name (``depth``, ``mask``, ``langsam``); ``None`` = the
    service default. ``max_points`` bounds the returned cloud; ``n_regions`` is the number of
    coarse regions along the principal axis. ``with_crops``: encode a PNG crop per region.
    """

    frame: Frame | None = None
    object_name: str = Field(min_length=1, max_length=200)
    task_text: str = Field(default="", max_length=2000)
    n_regions: int = Field(default=5, ge=1, le=32)
    max_points: int = Field(default=3000, ge=64, le=100_000)
    segmenter: str | None = None
    with_crops: bool = True


class Candidate(WireModel):
    """One object-sized cluster above the table, as the segmenter saw it.

    ``length_m`` >= ``width_m``: extents in the table plane; ``height_m``: top above the table.
    ``bbox_xyxy``: image box ``[x0, y0, x1, y1]`` (pixels, exclusive end). ``score``: how well it
    matches the query (higher is better; only comparable within one reply).
    """

    index: int = Field(ge=0)
    n_pixels: int = Field(ge=0)
    length_m: float = Field(ge=0)
    width_m: float = Field(ge=0)
    height_m: float = Field(ge=0)
    centroid_world: Vector3
    mean_rgb: list[float] = Field(min_length=3, max_length=3)
    colour_name: str = ""
    bbox_xyxy: list[int] = Field(min_length=4, max_length=4)
    score: float = 0.0
    chosen: bool = False


class SegmentReply(WireModel):
    """The object's partial cloud, its principal axis and its coarse regions.

    Clouds are (N, 3) float32 with N <= ``max_points``: ``points_camera`` (camera frame, metres),
    ``points_world`` (world frame), ``normals_world`` (unit, oriented toward the camera),
    ``colours`` (RGB in [0, 1]); ``pixel_index`` (N,) int32 is each point's ``row * W + col``.
    ``principal_axis_world`` (3,) unit vector (sign: its largest component is positive);
    ``length_m`` the extent along it. ``regions`` are ordered along the axis, their
    ``point_indices`` index these clouds. ``mask`` (H, W) bool: the object's pixels (before
    downsampling; with the depth holes it encloses); ``bbox_xyxy`` its box.
    ``table_plane_world`` (4,) ``[a, b, c, d]`` with ``a x + b y + c z + d = 0``, unit normal
    pointing to the camera side (``None`` where the segmenter did not fit one). ``candidates``: the
    clusters the choice was made among, with ``choice_reason``; ``choice_ambiguous`` when the query
    could not tell them apart. ``camera_position_world`` (3,): where the normals point to.
    """

    segmenter: str
    object_name: str
    frame_stamp_ns: int = 0
    frame_source: str = "request"
    points_camera: Rows3
    points_world: Rows3
    normals_world: Rows3
    colours: Rows3
    pixel_index: Annotated[np.ndarray, Array("int32", (-1,))]
    principal_axis_world: Vector3
    centroid_world: Vector3
    camera_position_world: Vector3
    length_m: float = Field(ge=0)
    regions: list[Region]
    n_points_before_downsampling: int = Field(ge=0)
    n_dropped: int = Field(ge=0)
    table_plane_world: Annotated[np.ndarray, Array("float64", (4,))] | None = None
    mask: Annotated[np.ndarray, Array("bool", (-1, -1))]
    bbox_xyxy: list[int] = Field(min_length=4, max_length=4)
    candidates: list[Candidate] = Field(default_factory=list)
    chosen_candidate: int | None = None
    choice_reason: str = ""
    choice_ambiguous: bool = False
    timings_ms: dict[str, float] = Field(default_factory=dict)
