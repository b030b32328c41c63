"""Messages every service shares: health, and small geometric value types."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, field_validator

from shared.messages import Array, WireModel
from shared.signing import Signature

#: A rigid transform, (4, 4) float64, finite.
Transform = Annotated[np.ndarray, Array("float64", (4, 4))]
#: A point or a direction, (3,) float64, finite.
Vector3 = Annotated[np.ndarray, Array("float64", (3,))]


class HealthRequest(WireModel):
    """Ask a service how it is doing."""


class HealthReply(WireModel):
    """A service's own view of itself: alive, ready, how loaded."""

    service: str
    instance: str
    version: str
    status: Literal["starting", "ok", "degraded", "stopping"] = "ok"
    uptime_s: float = Field(ge=0)
    inflight: int = Field(ge=0, default=0)
    queued: int = Field(ge=0, default=0)
    served: int = Field(ge=0, default=0)
    errors: int = Field(ge=0, default=0)
    loop_lag_ms: float = Field(ge=0, default=0.0)
    rss_mb: float = Field(ge=0, default=0.0)
    details: dict[str, str] = {}


class Echo(WireModel):
    """Payload of the bus benchmark and of transport tests: opaque bytes, echoed back."""

    data: bytes = b""
    values: Annotated[np.ndarray, Array("float32", None)] | None = None


class JointTrajectory(WireModel):
    """A time-parameterised joint trajectory, the only thing that commands motion.

    ``t_s`` (N,) float64 from 0, strictly increasing; ``q``/``qd``/``qdd`` (N, J) float64 in rad,
    rad/s, rad/s^2 for ``joint_names`` (J). ``valid_until_ns`` (unix ns): the robot bridge refuses
    it afterwards. ``gripper_width_m`` is the opening to command at the end (``None`` = leave as is).
    ``signature``: the planner's (:mod:`shared.signing`); the bridge runs nothing unsigned.
    """

    plan_id: str
    joint_names: list[str] = Field(min_length=1)
    t_s: Annotated[np.ndarray, Array("float64", (-1,), min_rows=2)]
    q: Annotated[np.ndarray, Array("float64", (-1, -1), min_rows=2)]
    qd: Annotated[np.ndarray, Array("float64", (-1, -1), min_rows=2)]
    qdd: Annotated[np.ndarray, Array("float64", (-1, -1), min_rows=2)]
    valid_until_ns: int
    gripper_width_m: float | None = Field(default=None, ge=0.0, le=0.2)
    label: str = ""
    signature: Signature | None = None


class Frame(WireModel):
    """One RGB-D frame in the scene-file format (see ``shared.scene``).

    ``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float32 metres, 0 or NaN = no return; ``K`` (3, 3)
    intrinsics; ``T_world_camera`` (4, 4) camera pose in the world (robot base) frame;
    ``mask`` (H, W) bool, optional object mask given with the frame.
    """

    rgb: Annotated[np.ndarray, Array("uint8", (-1, -1, 3))]
    depth: Annotated[np.ndarray, Array("float32", (-1, -1), finite=False)]
    K: Annotated[np.ndarray, Array("float64", (3, 3))]
    T_world_camera: Transform = Field(default_factory=lambda: np.eye(4))
    mask: Annotated[np.ndarray, Array("bool", (-1, -1))] | None = None
    stamp_ns: int = 0
    camera: str = "camera"


class Region(WireModel):
    """One coarse region of the object along its principal axis, for the reasoner to name.

    Distances in metres; ``axial_start_m``/``axial_end_m`` are positions along the principal axis
    relative to the object's centroid; ``width_m``/``thickness_m`` the extents along the second and
    third principal directions; ``off_axis_m`` the centroid's distance from the principal axis.
    ``point_indices`` (M,) int32 index the object cloud of the same reply. ``side``: a part on the
    side of the body (a mug's handle), not a slab along the axis; its axial span overlaps the slabs'.
    """

    index: int = Field(ge=0)
    centre_world: Annotated[np.ndarray, Array("float64", (3,))]
    point_indices: Annotated[np.ndarray, Array("int32", (-1,))]
    axial_start_m: float
    axial_end_m: float
    width_m: float = Field(ge=0)
    thickness_m: float = Field(ge=0)
    off_axis_m: float = Field(ge=0)
    point_fraction: float = Field(ge=0, le=1)
    mean_rgb: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0], min_length=3, max_length=3)
    crop_png: bytes = b""
    description: str = ""
    side: bool = False


def clean_part_name(name: str) -> str:
    """Part names are compared lower-case with single spaces: ``" Handle  End"`` -> ``"handle end"``."""
    return " ".join(name.strip().lower().split())


class PartPair(WireModel):
    """A query part and the exemplar part that plays the same role (screwdriver shaft <-> hammer
    handle): the reasoner's part matching and the transfer's alignment speak it alike."""

    query_part: str = Field(min_length=1, max_length=64)
    exemplar_part: str = Field(min_length=1, max_length=64)

    @field_validator("query_part", "exemplar_part")
    @classmethod
    def _clean(cls, v: str) -> str:
        return clean_part_name(v)
