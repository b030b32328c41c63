"""Object-state constraints derived from what the task does and what the parts afford, not from a
list of objects and tasks.

- **upright**: the object has a part that contains (affords ``contain``) and the task's function
  acts with the contents (one of :data:`CONTENT_ACTS`: drinking from it or pouring from it needs
  them in it when it is handed over) through a part of the object: a mug to drink, a bottle to
  pour, a ladle to serve. Bound :data:`UPRIGHT_BOUND_DEG`.
- **point_away**: each part that affords a sharp act (:data:`SHARP_ACTS`: it cuts or pierces) must
  not point at the person, whatever the task (a knife handed to spread still has a blade). Bound
  :data:`POINT_AWAY_BOUND_DEG`.

The sets name acts of the knowledge table's vocabulary (what a part does), never objects.
"""

from __future__ import annotations

from collections.abc import Iterable

from database.knowledge import KnowledgeTable, PartInfo
from shared.wire.reasoner import ObjectConstraint

#: Acts done with an object's contents: the contents must be in it at the handover.
CONTENT_ACTS = frozenset({"drink", "pour"})
#: Acts of a sharp part.
SHARP_ACTS = frozenset({"cut", "pierce"})
#: Largest tilt of a vessel with its contents from upright, deg.
UPRIGHT_BOUND_DEG = 15.0
#: Smallest angle between a sharp part's direction and the direction to the person, deg.
POINT_AWAY_BOUND_DEG = 60.0


def derive_constraints(table: KnowledgeTable, parts: Iterable[PartInfo],
                       function: str | None) -> list[ObjectConstraint]:
    """The constraints for an object with ``parts`` handed over for a task asking ``function`` (a
    function of ``table``, or ``None`` when the task was not understood)."""
    parts = list(parts)
    acts = set(table.functions[function].acts) if function in table.functions else set()
    out: list[ObjectConstraint] = []
    vessels = [p.name for p in parts if "contain" in p.affords]
    with_contents = sorted(acts & CONTENT_ACTS & {a for p in parts for a in p.affords})
    if vessels and with_contents:
        out.append(ObjectConstraint(
            kind="upright", bound_deg=UPRIGHT_BOUND_DEG, part=vessels[0],
            reason=f"the {vessels[0]} contains and the task ({function}) will {' and '.join(with_contents)} "
                   "its contents: keep it upright"))
    for p in parts:
        sharp = sorted(set(p.affords) & SHARP_ACTS)
        if sharp:
            out.append(ObjectConstraint(
                kind="point_away", bound_deg=POINT_AWAY_BOUND_DEG, part=p.name,
                reason=f"the {p.name} can {' and '.join(sharp)}: never point it at the person"))
    return out


def constraints_for(table: KnowledgeTable, object_class: str | None, function: str | None) -> list[ObjectConstraint]:
    """:func:`derive_constraints` for a class of ``table`` (none for a class it does not know)."""
    info = table.objects.get(object_class or "")
    return [] if info is None else derive_constraints(table, info.parts, function)
