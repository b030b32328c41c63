"""The ``mask`` segmenter: the object mask given with the frame, trusted as is."""

from __future__ import annotations

import numpy as np

from services.perception.candidates import summarise
from services.perception.errors import PerceptionError
from services.perception.frames import FrameView
from services.perception.segmenters.base import SEGMENTERS, Query, Segmentation
from services.perception.segmenters.depth import table_plane
from services.perception.settings import PerceptionSettings
from shared.errors import ErrorCode


def rows_in_mask(view: FrameView, mask: np.ndarray) -> np.ndarray:
    """Indices into the view's cloud of the valid pixels inside ``mask`` (H, W) bool."""
    return np.flatnonzero(mask.reshape(-1)[view.pixel_index])


class MaskSegmenter:
    """Object = the frame's ``mask`` where depth is valid; the table is fitted on the rest."""

    name = "mask"

    def __init__(self, settings: PerceptionSettings) -> None:
        self.settings = settings

    def segment(self, view: FrameView, query: Query) -> Segmentation:
        if view.mask is None:
            raise PerceptionError(ErrorCode.MASK_MISSING,
                                  "the mask segmenter needs a frame with a mask")
        rows = rows_in_mask(view, view.mask)
        if len(rows) == 0:
            raise PerceptionError(ErrorCode.NO_OBJECT,
                                  f"the mask holds {int(view.mask.sum())} pixels, none with valid depth")
        outside = np.setdiff1d(np.arange(len(view.pixel_index)), rows, assume_unique=True)
        plane = table_plane(view, self.settings.plane_distance_m, outside)
        mask = np.zeros(view.shape, dtype=bool)
        mask.reshape(-1)[view.pixel_index[rows]] = True
        candidate = summarise(view, rows, plane, 0)
        candidate.chosen = True
        return Segmentation(mask=mask, plane_camera=None if plane is None else plane.plane,
                            candidates=[candidate], chosen=0, reason="the mask given with the frame")


@SEGMENTERS.register("mask")
def _make(settings: PerceptionSettings) -> MaskSegmenter:
    return MaskSegmenter(settings)
