"""Which end is held: how often the library's end readings put an exemplar's held part on a held-out
object's held part, before and after :func:`services.transfer.retrieval.agree_on_ends` (``eval ends``;
the README's "Which end is held" figures).

For each library exemplar, procedural shapes of its class at held-out seeds (neither the library's
generator seeds nor ``eval toh``'s), random partial views of each, ranked against the library with the
exemplar's own class left out (``loco``: all a left-out class has) and in (``own_in``). Each of the
``top_k`` most similar entries reads the view's ends one way round (:func:`~services.transfer.retrieval.
held_end`); a reading is right when it puts the entry's held parts toward the end of the view's
principal axis where the object's own held parts lie. Counted for the most similar entry (``best``),
every entry (``all``) and the entries of the object's own class (``own``); an entry that cannot say
(:func:`held_end` 0) is not counted. A view where the held parts are all or none of the points has no
held end and is skipped.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

#: ``(mode, exclude the own class?)``, in the report's order.
MODES: tuple[tuple[str, bool], ...] = (("loco", True), ("own_in", False))
WHICH: tuple[str, ...] = ("best", "all", "own")
STAGES: tuple[str, ...] = ("before", "after")


@dataclass(frozen=True)
class EndsSettings:
    """``seeds``: the generator seeds of the held-out shapes of each class; ``views`` partial views
    of each shape (``n_points`` at most) from one random stream seeded ``rng_seed``; ``classes``:
    only the exemplars of these classes are queried (``None``: all; the library ranked is whole)."""

    top_k: int = 8
    seeds: tuple[int, ...] = (8300, 8301, 8302)
    views: int = 3
    n_points: int = 3000
    rng_seed: int = 13
    classes: tuple[str, ...] | None = None


#: How many of ``eval toh``'s shape seeds (one per shape of a pair, counting up from its first) are
#: kept out of a held-out run.
EVAL_TOH_SEEDS = 100


def reserved_seeds() -> set[int]:
    """The seeds a held-out shape must not have: the library's generator seeds
    (``database.exemplars.DEFAULT_ENTRIES``) and ``eval toh``'s (:data:`EVAL_TOH_SEEDS` from its
    ``SHAPE_SEED``)."""
    from cli.evaluation.toh.pairs import SHAPE_SEED
    from database.exemplars import DEFAULT_ENTRIES

    return {entry[4] for entry in DEFAULT_ENTRIES} | set(range(SHAPE_SEED, SHAPE_SEED + EVAL_TOH_SEEDS))


def not_held_out(seeds: tuple[int, ...] | list[int]) -> list[int]:
    """Those of ``seeds`` that are a library seed or one of ``eval toh``'s (:func:`reserved_seeds`)."""
    reserved = reserved_seeds()
    return [s for s in seeds if s in reserved]


@dataclass
class _Tally:
    right: dict[tuple[str, str, str], int] = field(default_factory=dict)
    total: dict[tuple[str, str, str], int] = field(default_factory=dict)

    def add(self, mode: str, which: str, before: bool, after: bool) -> None:
        for stage, ok in zip(STAGES, (before, after), strict=True):
            key = (mode, which, stage)
            self.right[key] = self.right.get(key, 0) + int(ok)
            self.total[key] = self.total.get(key, 0) + 1


def evaluate_ends(settings: EndsSettings = EndsSettings(), library: list | None = None) -> dict:
    """The counts: ``{"settings", "views": rendered views with a held end, "results": {mode: {which:
    {stage: {"right", "total", "percent"}}}}}`` (``percent`` ``None`` where ``total`` is 0).
    ``library``: the exemplars to rank against (default: :func:`database.exemplars.load_library`).
    :class:`ValueError` for a class of ``settings.classes`` the library has no exemplar of."""
    from database.exemplars import load_library
    from services.transfer.partial_views import render_partial
    from services.transfer.retrieval import ShapeIndex, agree_on_ends, held_end, held_part_indices, signature
    from services.transfer.training import generated_shape

    library = load_library() if library is None else library
    wanted = None if settings.classes is None else {c.lower() for c in settings.classes}
    unknown = sorted((wanted or set()) - {ex.object_class.lower() for ex in library})
    if unknown:
        raise ValueError(f"no library exemplar of {', '.join(unknown)}")
    index = ShapeIndex()
    for ex in library:
        index.add(ex.id, ex.object_class, ex.vertices, ex.faces, ex.part_labels, len(ex.part_names))
    held = {ex.id: held_part_indices(ex.part_names, ex.human_parts) for ex in library}
    rng = np.random.default_rng(settings.rng_seed)
    tally, n_views = _Tally(), 0
    for ex in library:
        if wanted is not None and ex.object_class.lower() not in wanted:
            continue
        for seed in settings.seeds:
            shape = generated_shape(ex.object_class, seed)
            own_held = [shape.part_names.index(h) for h in ex.human_parts if h in shape.part_names]
            for _ in range(settings.views):
                points, nearest, _ = render_partial(shape, rng, n_points=settings.n_points)
                is_held = np.isin(shape.part_labels[nearest], own_held)
                if not is_held.any() or is_held.all():
                    continue
                n_views += 1
                query = signature(points)
                along = (points - query.centre) @ query.axis
                truth = np.sign(along[is_held].mean() - along[~is_held].mean())
                for mode, leave_out in MODES:
                    ranked = index.rank(points, exclude_classes=[ex.object_class] if leave_out else [],
                                        query=query)[:settings.top_k]
                    agreed = agree_on_ends(points, query, ranked, held)
                    for i, (before, after) in enumerate(zip(ranked, agreed, strict=True)):
                        side_before = held_end(points, query, before, held[before.exemplar_id])
                        if side_before == 0:
                            continue
                        right = (side_before == truth, held_end(points, query, after, held[after.exemplar_id]) == truth)
                        tally.add(mode, "all", *right)
                        if i == 0:
                            tally.add(mode, "best", *right)
                        if before.object_class == ex.object_class:
                            tally.add(mode, "own", *right)
    results: dict = {}
    for mode, _ in MODES:
        for which in WHICH:
            for stage in STAGES:
                right, total = tally.right.get((mode, which, stage), 0), tally.total.get((mode, which, stage), 0)
                results.setdefault(mode, {}).setdefault(which, {})[stage] = {
                    "right": right, "total": total, "percent": round(100.0 * right / total, 1) if total else None}
    return {"settings": asdict(settings), "views": n_views, "results": results}


def _cell(count: dict) -> str:
    percent = "-" if count["percent"] is None else f"{count['percent']:.0f} %"
    return f"{count['right']}/{count['total']} ({percent})"


#: How the table names the modes and readings.
LABELS: dict[str, str] = {"loco": "left out", "own_in": "in", "best": "the most similar", "all": "all top k",
                          "own": "the own class's"}


def markdown(report: dict) -> str:
    """The counts as a Markdown table: one row per mode and reading (none where nothing was read),
    right/total and % before and after the agreement."""
    s = report["settings"]
    lines = [f"Held-out end readings: seeds {', '.join(map(str, s['seeds']))}, {s['views']} views per shape, "
             f"top {s['top_k']}; {report['views']} views with a held end.", "",
             "| own class | readings of | right before agree_on_ends | after |", "|---|---|---|---|"]
    for mode, per_which in report["results"].items():
        for which, stages in per_which.items():
            if not stages["before"]["total"]:  # the own class's readings with the own class left out
                continue
            lines.append(f"| {LABELS[mode]} | {LABELS[which]} | {_cell(stages['before'])} | {_cell(stages['after'])} |")
    return "\n".join(lines)
