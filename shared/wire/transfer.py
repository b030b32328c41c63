"""Messages of the transfer service: human-grasp affordance transfer onto a query cloud."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field

from shared.messages import Array, WireModel
from shared.wire.common import PartPair, Transform, Vector3


class TransferRequest(WireModel):
    """Transfer the exemplar's human-grasp affordance onto a query cloud.

    ``points`` (N, 3) float32, the query object's partial cloud in the world frame (metres);
    ``normals`` (N, 3) float32, optional, oriented toward the camera; ``camera_position`` (3,)
    world frame, optional, used to orient normals when they are not given.
    ``query_part_centres`` maps query part names to their rough 3-D centres (part localisation);
    ``alignment_parts`` are the matched pairs whose centres define the alignment axis (default: the
    pairs of ``part_mapping`` whose query part has a centre). ``up`` (3,) world, optional: the
    normal of the table the object rests on; without two part centres the alignment also tries the
    object standing upright on it.
    """

    points: Annotated[np.ndarray, Array("float32", (-1, 3), min_rows=1)]
    normals: Annotated[np.ndarray, Array("float32", (-1, 3))] | None = None
    camera_position: Vector3 | None = None
    exemplar_id: str = Field(min_length=1)
    part_mapping: list[PartPair] = []
    query_part_centres: dict[str, Vector3] = {}
    alignment_parts: list[PartPair] = []
    up: Vector3 | None = None
    #: Exemplar parts whose whole extent is the human area (heat 1 there, 0 elsewhere), instead of
    #: the exemplar's hand-sized contact patch: for an object chosen by shape, with no held regions
    #: of its own, the person may hold the part anywhere (issue 15 item 5). Empty: the patch.
    area_parts: list[str] = Field(default=[], max_length=16)


class Alignment(WireModel):
    """The similarity that took the query cloud into the exemplar's frame.

    ``T_exemplar_world`` (4, 4): ``x_exemplar = scale * R @ x_world + t`` (the upper 3x3 block is
    ``scale * R``). ``method``: ``part_axis`` (axis through matched part centres), or, when
    fewer than two matched centres are known, ``principal_axis`` (PCA) or ``upright`` (standing on
    the request's ``up``), whichever fits better.
    ``chamfer_m``: mean distance of the aligned query points to the exemplar surface.
    """

    T_exemplar_world: Transform
    rotation: Annotated[np.ndarray, Array("float64", (3, 3))]
    translation_m: Vector3
    scale: float = Field(gt=0)
    method: str
    axis_pairs: list[PartPair] = []
    roll_deg: float = 0.0
    chamfer_m: float = Field(ge=0)


class TransferReply(WireModel):
    """Per-point human-grasp heat in [0, 1] and the binary human area, for the request's points.

    ``human_heat`` (N,) float32, ``human_area`` (N,) bool. ``method`` names the lookup
    (``diffusion_net`` or ``xyz_nearest``), ``feature`` the network input (``xyz``, ``hks``, ``wks``),
    ``model`` the weights' identifier. ``timings_ms`` per step: ``alignment``, ``operators``,
    ``network``, ``lookup``, ``total``.
    """

    human_heat: Annotated[np.ndarray, Array("float32", (-1,))]
    human_area: Annotated[np.ndarray, Array("bool", (-1,))]
    alignment: Alignment
    exemplar_id: str
    method: str
    feature: str
    model: str
    timings_ms: dict[str, float] = {}


class RetrieveRequest(WireModel):
    """Which library exemplars look like this partial cloud? ``points`` (N, 3) float32 world metres;
    ``exclude_classes``: object classes to leave out (their entries and entries built from them);
    ``top_k``: how many ranked entries to return."""

    points: Annotated[np.ndarray, Array("float32", (-1, 3), min_rows=1)]
    exclude_classes: list[str] = Field(default=[], max_length=64)
    top_k: int = Field(default=5, ge=1, le=100)


class RetrievedExemplar(WireModel):
    """One ranked entry: ``similarity`` in (0, 1] of the shape signatures (1 = identical)."""

    exemplar_id: str
    object_class: str
    part_names: list[str]
    human_parts: list[str]
    similarity: float = Field(ge=0.0, le=1.0)
    #: The task the exemplar's human-grasp area was annotated for.
    task: str = ""
    #: Where on the query each of the exemplar's parts would lie (world, m), read off the exemplar's
    #: most similar ray-cast view slice by slice; empty when that view cannot tell the ends apart.
    part_centres: dict[str, Vector3] = {}


class RetrieveReply(WireModel):
    """Entries best first; ``confidence`` in [0, 1] (the best similarity, discounted when another
    class is nearly as similar); ``signature`` names the shape signature used."""

    ranked: list[RetrievedExemplar]
    confidence: float = Field(ge=0.0, le=1.0)
    signature: str
