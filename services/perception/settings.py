"""Settings of the perception service (env ``AFT_PERCEPTION_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from shared.settings import EnvSettings


class PerceptionSettings(EnvSettings):
    """``AFT_PERCEPTION_SEGMENTER`` (default ``depth``), ``AFT_PERCEPTION_MAX_FRAME_AGE_S`` ...

    ``min_object_points``: an object cloud with fewer valid pixels is ``CLOUD_TOO_SMALL``.
    ``cluster_voxel_m``: voxel edge of the depth segmenter's clustering (gaps wider than this split
    objects). ``langsam_checkpoint``: the local SAM 2 checkpoint the ``langsam`` segmenter needs.
    """

    ENV_PREFIX = "AFT_PERCEPTION_"

    segmenter: str = "depth"
    max_frame_age_s: float = Field(default=5.0, gt=0)
    min_object_points: int = Field(default=100, ge=10)
    plane_distance_m: float = Field(default=0.01, gt=0)
    min_height_m: float = Field(default=0.003, ge=0)
    cluster_voxel_m: float = Field(default=0.01, gt=0)
    max_object_size_m: float = Field(default=0.8, gt=0)
    langsam_sam_type: str = "sam2.1_hiera_small"
    langsam_checkpoint: Path | None = None
    langsam_box_threshold: float = Field(default=0.3, ge=0, le=1)
    hand_detector: str = ""
    hand_image_mirrored: bool = False
