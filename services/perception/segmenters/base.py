"""The segmenter interface and its registry (:data:`SEGMENTERS`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from services.perception.errors import PerceptionError
from services.perception.frames import FrameView
from services.perception.settings import PerceptionSettings
from shared.registry import Registry
from shared.wire.perception import Candidate, PerceptionErrorCode


@dataclass(frozen=True)
class Query:
    """What to look for: the object's name and, optionally, the task sentence (may hold cues)."""

    object_name: str
    task_text: str = ""


@dataclass
class Segmentation:
    """A segmenter's answer.

    ``mask`` (H, W) bool: the object's pixels (its cloud: those with valid depth); ``plane_camera`` (4,) the
    support plane in the camera frame (unit normal toward the camera) or ``None``;
    ``candidates`` the clusters considered, ``chosen`` the index of the object among them.
    """

    mask: np.ndarray
    plane_camera: np.ndarray | None = None
    candidates: list[Candidate] = field(default_factory=list)
    chosen: int | None = None
    reason: str = ""
    ambiguous: bool = False


class Segmenter(Protocol):
    """Finds the queried object's pixels in a frame; raises :class:`PerceptionError` when it cannot."""

    name: str

    def segment(self, view: FrameView, query: Query) -> Segmentation: ...


SegmenterFactory = Callable[[PerceptionSettings], Segmenter]
#: The segmenters by name (each module of this package registers its own); an unknown name is a
#: :class:`PerceptionError` ``UNKNOWN_SEGMENTER``.
SEGMENTERS: Registry[SegmenterFactory] = Registry("segmenter", code=PerceptionErrorCode.UNKNOWN_SEGMENTER,
                                                  error=PerceptionError)


def create(name: str, settings: PerceptionSettings) -> Segmenter:
    """Build the segmenter ``name``; raises ``UNKNOWN_SEGMENTER`` or the factory's own
    ``SEGMENTER_UNAVAILABLE``."""
    return SEGMENTERS.get(name)(settings)
