"""Wire models of the llm-reasoner: task reasoning, part localisation, retrieval + part matching.

Each RPC has a request, an *answer* (what a provider must produce; its JSON schema is what an LLM is
asked to fill) and a reply (the answer plus provenance: which provider and model answered, whether
the offline fallback stood in, whether it came from the cache).

Part names are lower-case, stripped strings. A reasoner that does not know the object or the task
says so instead of inventing: ``human_parts`` empty, ``object_class`` ``None`` when the object is
unknown, ``confidence`` at most 0.1 and a rationale that names what it does not know; ``match``
then answers ``exemplar_id = None``. Such answers are replies, not errors: callers compare
``confidence`` with their own threshold.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, field_validator

from shared.messages import Array, WireModel
from shared.wire.common import PartPair, Region, clean_part_name

#: A part name: lower-case, stripped, 1-64 characters.
PartName = Annotated[str, Field(min_length=1, max_length=64)]
Confidence = Annotated[float, Field(ge=0.0, le=1.0)]


_clean_part = clean_part_name


def _clean_parts(names: list[str]) -> list[str]:
    out: list[str] = []
    for n in names:
        c = _clean_part(n)
        if c and c not in out:
            out.append(c)
    return out


class Provenance(WireModel):
    """Who answered: the provider and model, and how."""

    provider: str
    model: str = ""
    prompt_version: str = ""
    #: The configured provider failed and the offline reasoner answered instead.
    fallback_used: bool = False
    #: Why the fallback was used (the primary provider's error code), empty otherwise.
    fallback_reason: str = ""
    cached: bool = False


# --------------------------------------------------------------------------------------------------
# task reasoning
# --------------------------------------------------------------------------------------------------


class TaskRequest(WireModel):
    """Object + post-handover task, e.g. ``("screwdriver", "hammer a nail")``."""

    object_name: str = Field(min_length=1, max_length=200)
    task_text: str = Field(min_length=1, max_length=1000)
    #: The object's part names when known (empty: the reasoner fills them in from its knowledge table
    #: and exemplar library); a held or free part outside them is a bad answer.
    known_part_names: list[PartName] = Field(default_factory=list, max_length=32)

    _clean = field_validator("known_part_names")(_clean_parts)


class ObjectConstraint(WireModel):
    """A state the object must keep while the robot carries and presents it.

    ``upright``: the object's up (as it stood when grasped) stays within ``bound_deg`` of the world's
    up (a mug with a drink in it); ``point_away``: the direction from the object's centre to
    ``part`` (a blade, the tines) stays more than ``bound_deg`` from the direction to the person.
    ``reason`` says what it was derived from."""

    kind: Literal["upright", "point_away"]
    bound_deg: float = Field(gt=0.0, lt=180.0)
    part: PartName | None = None
    reason: str = Field(default="", max_length=500)


class TaskAnswer(WireModel):
    """How the task is done and which parts the person holds / must stay free."""

    #: Canonical object class (``"spoon"``), ``None`` when the object is not known.
    object_class: str | None
    how_task_is_done: str = Field(max_length=2000)
    #: Part(s) the person holds for the task; empty = the reasoner does not know.
    human_parts: list[PartName]
    #: Part(s) that must stay free for the task (the robot may grasp there, the person needs them).
    free_parts: list[PartName]
    rationale: str = Field(max_length=2000)
    confidence: Confidence
    #: What the task needs the object's working part to do (``"strike"``, ``"pry"``, ``"pour"``),
    #: also when the object is unknown; ``None`` when the task was not understood.
    task_function: str | None = Field(default=None, max_length=64)

    _clean = field_validator("human_parts", "free_parts")(_clean_parts)

    @field_validator("object_class")
    @classmethod
    def _clean_class(cls, v: str | None) -> str | None:
        return _clean_part(v) or None if v is not None else None


class TaskReply(TaskAnswer, Provenance):
    """Task reasoning plus provenance, and the object-state constraints the reasoner derives from
    the knowledge table for the answer's object class and task function, whichever provider answered
    (safety rules, not a model's opinion; empty when the table does not know the class)."""

    object_name: str
    constraints: list[ObjectConstraint] = Field(default_factory=list, max_length=8)


# --------------------------------------------------------------------------------------------------
# part localisation
# --------------------------------------------------------------------------------------------------


class LocaliseRequest(WireModel):
    """Coarse regions along the object's principal axis (ordered along it), to be named."""

    object_name: str = Field(min_length=1, max_length=200)
    task_text: str = Field(default="", max_length=1000)
    regions: list[Region] = Field(min_length=1, max_length=64)
    object_length_m: float = Field(gt=0.0, le=5.0)
    #: Part names to choose from (e.g. from task reasoning or the knowledge table); empty = any.
    known_part_names: list[PartName] = Field(default_factory=list, max_length=16)

    _clean = field_validator("known_part_names")(_clean_parts)


class PartLabel(WireModel):
    """The part one region belongs to."""

    region_index: int = Field(ge=0)
    part: PartName
    confidence: Confidence

    @field_validator("part")
    @classmethod
    def _clean(cls, v: str) -> str:
        return _clean_part(v)


class LocaliseAnswer(WireModel):
    """One label per region; ``part == "unknown"`` where the reasoner cannot tell."""

    labels: list[PartLabel]


class LocaliseReply(LocaliseAnswer, Provenance):
    """Labels plus the rough 3-D part centres they give."""

    #: part -> (3,) float64 world centre: mean of the centres of the regions with that label,
    #: weighted by their point counts (``"unknown"`` regions excluded).
    part_centres: dict[str, Annotated[np.ndarray, Array("float64", (3,))]] = Field(default_factory=dict)


# --------------------------------------------------------------------------------------------------
# retrieval + part matching
# --------------------------------------------------------------------------------------------------


class ExemplarSummary(WireModel):
    """What the reasoner needs to know of one database exemplar."""

    id: str = Field(min_length=1, max_length=200)
    object_class: str
    task: str
    part_names: list[PartName] = Field(min_length=1)
    human_parts: list[PartName]
    #: How much the observed object looks like this exemplar (shape retrieval, in (0, 1]), when the
    #: object is one the reasoner does not know and the exemplars were retrieved by shape.
    shape_similarity: float | None = Field(default=None, ge=0.0, le=1.0)

    _clean = field_validator("part_names", "human_parts")(_clean_parts)


class MatchRequest(WireModel):
    """Object + task + its parts; ``exemplars`` empty = the service reads the database library."""

    object_name: str = Field(min_length=1, max_length=200)
    task_text: str = Field(min_length=1, max_length=1000)
    query_parts: list[PartName] = Field(default_factory=list, max_length=16)
    exemplars: list[ExemplarSummary] = Field(default_factory=list, max_length=500)

    _clean = field_validator("query_parts")(_clean_parts)


class MatchAnswer(WireModel):
    """The most functionally similar exemplar and the part mapping onto it.

    ``alignment_parts``: the two pairs of ``part_mapping`` whose centres define the alignment axis
    (query centre of pair 0 -> pair 1 aligned with exemplar centre of pair 0 -> pair 1).
    """

    exemplar_id: str | None
    part_mapping: list[PartPair]
    alignment_parts: list[PartPair] = Field(max_length=2)
    human_parts_on_exemplar: list[PartName]
    confidence: Confidence
    rationale: str = Field(max_length=2000)

    _clean = field_validator("human_parts_on_exemplar")(_clean_parts)


class MatchReply(MatchAnswer, Provenance):
    """Match plus provenance."""
