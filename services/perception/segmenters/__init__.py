"""Segmenters: plug-ins that find the queried object's pixels (``depth`` default, ``mask``, ``langsam``)."""

from services.perception.segmenters import depth, langsam, mask
from services.perception.segmenters.base import Query, Segmentation, Segmenter, create, names, register

__all__ = ["Query", "Segmentation", "Segmenter", "create", "depth", "langsam", "mask", "names", "register"]
