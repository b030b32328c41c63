"""Messages every service shares: health, and small geometric value types."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from shared.messages import Array, WireModel

#: A rigid transform, (4, 4) float64, finite.
Transform = Annotated[np.ndarray, Array("float64", (4, 4))]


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
