"""The ``langsam`` segmenter: an adapter for LangSAM (GroundingDINO boxes + SAM 2 masks from text).

It loads only where the ``lang_sam`` package and its weights are present locally: a SAM 2
checkpoint file named by ``AFT_PERCEPTION_LANGSAM_CHECKPOINT`` and GroundingDINO in the Hugging
Face cache (the hub is put offline, so nothing is downloaded); otherwise creating it raises
``SEGMENTER_UNAVAILABLE`` saying what is missing. Each detected mask is cleaned by
:func:`clean_mask_rows` (table and bleed removed in 3-D); the most confident one wins.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from services.perception.candidates import summarise
from services.perception.clusters import label_clusters
from services.perception.errors import PerceptionError
from services.perception.frames import FrameView
from services.perception.plane import SupportPlane
from services.perception.segmenters.base import SEGMENTERS, Query, Segmentation
from services.perception.segmenters.depth import NOISE_SIGMAS, table_plane
from services.perception.segmenters.mask import rows_in_mask
from services.perception.settings import PerceptionSettings
from shared.errors import ErrorCode

log = logging.getLogger(__name__)


def _unavailable(message: str) -> PerceptionError:
    return PerceptionError(ErrorCode.SEGMENTER_UNAVAILABLE, message)


class LangSamSegmenter:
    """Open-vocabulary masks from the object name; see the module docstring."""

    name = "langsam"

    def __init__(self, settings: PerceptionSettings) -> None:
        self.settings = settings
        if importlib.util.find_spec("lang_sam") is None:
            raise _unavailable("the langsam segmenter needs the lang_sam package "
                               "(pip install lang-sam) and its weights in the local cache")
        checkpoint = settings.langsam_checkpoint
        if checkpoint is None or not checkpoint.is_file():
            raise _unavailable(f"the langsam segmenter needs a local SAM 2 checkpoint: "
                               f"AFT_PERCEPTION_LANGSAM_CHECKPOINT is {checkpoint or 'not set'}")
        os.environ["HF_HUB_OFFLINE"] = "1"
        os.environ["TRANSFORMERS_OFFLINE"] = "1"
        try:
            from lang_sam import LangSAM

            self.model: Any = LangSAM(sam_type=settings.langsam_sam_type, ckpt_path=str(checkpoint))
        except Exception as exc:  # missing weights surface as many exception types
            raise _unavailable(f"LangSAM could not load its weights offline: {type(exc).__name__}: {exc}") from exc
        log.info("LangSAM %s loaded", settings.langsam_sam_type)

    def _masks(self, rgb: np.ndarray, prompt: str) -> tuple[np.ndarray, np.ndarray]:
        """(K, H, W) bool masks and (K,) scores for ``prompt``."""
        from PIL import Image

        result = self.model.predict([Image.fromarray(rgb)], [prompt],
                                    box_threshold=self.settings.langsam_box_threshold)[0]
        masks = np.asarray(result.get("masks", []), dtype=bool).reshape(-1, *rgb.shape[:2])
        scores = np.asarray(result.get("scores", np.ones(len(masks))), dtype=np.float64).reshape(-1)
        return masks, scores

    def segment(self, view: FrameView, query: Query) -> Segmentation:
        masks, scores = self._masks(view.rgb, query.object_name)
        return segmentation_from_masks(view, masks, scores, self.settings, f"LangSAM's {query.object_name!r}")


def clean_mask_rows(view: FrameView, mask: np.ndarray, plane: SupportPlane | None, settings: PerceptionSettings,
                    ) -> np.ndarray:
    """Rows (indices into the view's cloud) of an image mask's object, without its bleed.

    The core is the largest 3-D cluster of the mask's pixels standing clear of the table (above
    its noise band); of the mask's other pixels only those within reach of the core are kept: the
    object's base, a band's height below the core, but not the table beside it or the background
    the mask spilled onto.
    """
    rows = rows_in_mask(view, mask)
    clear = rows
    reach_m = 1.5 * settings.cluster_voxel_m
    if plane is not None:
        band_m = max(settings.min_height_m, NOISE_SIGMAS * plane.noise_m)
        clear = rows[plane.heights(view.points_camera[rows]) > band_m]
        reach_m = 1.25 * band_m
    if len(clear) == 0:
        return clear
    core = clear[label_clusters(view.points_camera[clear], settings.cluster_voxel_m) == 0]
    distance, _ = cKDTree(view.points_camera[core]).query(view.points_camera[rows], distance_upper_bound=reach_m)
    return rows[np.isfinite(distance)]


def segmentation_from_masks(view: FrameView, masks: np.ndarray, scores: np.ndarray, settings: PerceptionSettings,
                            source: str) -> Segmentation:
    """The most confident of the detector's ``masks`` (K, H, W) bool with ``scores`` (K,), each
    cleaned by :func:`clean_mask_rows`; the others are reported as candidates."""
    if len(masks) == 0:
        raise PerceptionError(ErrorCode.NO_OBJECT, f"{source}: nothing detected")
    outside = np.flatnonzero(~masks.any(axis=0).reshape(-1)[view.pixel_index])
    plane = table_plane(view, settings.plane_distance_m, outside)
    candidates, kept_rows = [], []
    for mask, score in zip(masks, scores, strict=True):
        rows = clean_mask_rows(view, mask, plane, settings)
        if len(rows) == 0:
            continue
        c = summarise(view, rows, plane, len(candidates))
        c.score = float(score)
        candidates.append(c)
        kept_rows.append(rows)
    if not candidates:
        raise PerceptionError(ErrorCode.NO_OBJECT,
                              f"{source}: {len(masks)} masks, none with valid depth above the table")
    order = np.argsort([-c.score for c in candidates])
    best = int(order[0])
    candidates[best].chosen = True
    mask = np.zeros(view.shape, dtype=bool)
    mask.reshape(-1)[view.pixel_index[kept_rows[best]]] = True
    best_score = candidates[best].score
    ambiguous = len(candidates) > 1 and candidates[int(order[1])].score > 0.9 * best_score
    return Segmentation(mask=mask, plane_camera=None if plane is None else plane.plane, candidates=candidates,
                        chosen=best, ambiguous=ambiguous,
                        reason=f"{source}: the most confident of {len(candidates)} masks (score {best_score:.2f})")


@SEGMENTERS.register("langsam")
def _make(settings: PerceptionSettings) -> LangSamSegmenter:
    return LangSamSegmenter(settings)
