"""The perception service process."""

from __future__ import annotations

from shared.service import Service


class PerceptionService(Service):
    """Perception: RGB-D frame -> the object's partial cloud, normals, principal axis, coarse regions."""

    name = "perception"
