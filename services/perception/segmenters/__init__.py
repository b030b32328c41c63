"""Segmenters: plug-ins that find the queried object's pixels (``depth`` default, ``mask``, ``langsam``)."""

from services.perception.segmenters import depth, langsam, mask
from services.perception.segmenters.base import SEGMENTERS, Query, Segmentation, Segmenter, create

__all__ = ["SEGMENTERS", "Query", "Segmentation", "Segmenter", "create", "depth", "langsam", "mask"]
