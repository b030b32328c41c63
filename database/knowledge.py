"""The knowledge table of the offline reasoner (``database/knowledge.json``) and its look-ups.

The table lists tools, their parts in order along the principal axis, what each part does and
affords (and the names of places on it: a knife blade's "tip", a bottle's "bottom"), which part a
person holds for the object's conventional uses, per-part shape priors and part-name synonyms; and
a lexicon: ``functions`` (verbs grouped by what the task needs the working part to do, with the
things they are done to) and ``nouns`` (kinds of objects and their hypernym). Tasks are read with
:mod:`database.lexicon`, not looked up as phrases; no embeddings, so the onboard footprint stays
small.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, model_validator

from database.lexicon import (
    FunctionWords,
    Instrument,
    head_match,
    instrument_phrases,
    name_tokens,
    phrase_score,
    read_function,
    stem,
    tokens,
)

__all__ = ["DEFAULT_PATH", "FunctionInfo", "KnowledgeTable", "ObjectInfo", "PartInfo", "Resolved", "TaskReading",
           "Use", "jaccard", "load_knowledge", "phrase_score", "stem", "tokens"]

DEFAULT_PATH = Path(__file__).with_name("knowledge.json")

#: Similarity of two different tasks (or object classes) with identical tags: below a same-class match.
RELATED_CAP = 0.8
#: Shape features a prior may constrain (see the table's ``about``).
SHAPE_FEATURES = ("width_rel", "flatness", "width_to_length", "off_axis_rel", "length_frac")
#: How surely a name resolved through a hypernym ("cleaver" -> knife) names the class, relative
#: to one of the class's own names.
HYPERNYM_FACTOR = 0.9
#: Below this a name does not resolve.
MIN_NAME_SCORE = 0.85


def jaccard(a: set[str] | list[str], b: set[str] | list[str]) -> float:
    a, b = set(a), set(b)
    return len(a & b) / len(a | b) if a | b else 0.0


# --------------------------------------------------------------------------------------------------
# the table
# --------------------------------------------------------------------------------------------------


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Range = tuple[float, float]


class PartInfo(_Model):
    """One part: what it does, what it affords (task acts it can perform), the names of places on
    it (``features``: "tip", "bottom", "back") and its shape prior."""

    name: str = ""
    function: str
    affords: list[str]
    features: list[str] = []
    shape: dict[str, Range] = {}

    @model_validator(mode="after")
    def _check_shape(self) -> PartInfo:
        for feature, (lo, hi) in self.shape.items():
            if feature not in SHAPE_FEATURES:
                raise ValueError(f"unknown shape feature {feature!r}; known: {SHAPE_FEATURES}")
            if not 0.0 <= lo <= hi:
                raise ValueError(f"shape range {feature} [{lo}, {hi}] is not ordered and non-negative")
        return self


class Use(_Model):
    """A conventional use of an object: the function, the part(s) held and the part(s) kept free."""

    function: str
    human_parts: list[str] = Field(min_length=1)
    free_parts: list[str] = Field(min_length=1)
    how: str
    rationale: str


class ObjectInfo(_Model):
    #: Other names of the class (synonyms); kinds of it are in the table's ``nouns``.
    names: list[str] = []
    tags: list[str]
    #: Parts in order along the principal axis.
    parts: list[PartInfo] = Field(min_length=1)
    #: Conventional uses, the usual one first.
    uses: list[Use] = []

    @property
    def part_names(self) -> list[str]:
        return [p.name for p in self.parts]

    @property
    def affordances(self) -> frozenset[str]:
        return frozenset(a for p in self.parts for a in p.affords)

    def part(self, name: str) -> PartInfo:
        return next(p for p in self.parts if p.name == name)

    def use(self, function: str) -> Use | None:
        return next((u for u in self.uses if u.function == function), None)


class FunctionInfo(_Model):
    """What a task asks of the working part (``acts``, matched against the parts' ``affords``),
    the verbs that ask it and the things it is typically done to."""

    acts: list[str] = Field(min_length=1)
    tags: list[str]
    verbs: list[str] = Field(min_length=1)
    patients: list[str] = []

    def all_phrases(self) -> list[str]:
        return [*self.verbs, *self.patients]


@dataclass(frozen=True)
class Resolved:
    """A look-up result: the table's key and how well the text matched it, in (0, 1]."""

    key: str
    score: float


@dataclass(frozen=True)
class TaskReading:
    """A task read for one object: the function it asks for (``None``: not understood), how surely,
    the words that told it, and the object's part the task names as doing the work, if any."""

    function: str | None
    score: float
    cue: str
    working_part: str | None = None


#: How many task texts a table's :meth:`KnowledgeTable.resolve_task` remembers.
RESOLVED_TASKS_KEPT = 1024


class KnowledgeTable(_Model):
    version: int
    about: str = ""
    functions: dict[str, FunctionInfo]
    generic_parts: dict[str, PartInfo]
    part_synonyms: dict[str, list[str]]
    #: Kinds of objects and their hypernym (``"cleaver": "knife"``): a class, a name of one, or
    #: another noun of this map.
    nouns: dict[str, str] = {}
    objects: dict[str, ObjectInfo]

    @model_validator(mode="after")
    def _check_references(self) -> KnowledgeTable:
        for name, obj in self.objects.items():
            names = obj.part_names
            if len(set(names)) != len(names) or not all(names):
                raise ValueError(f"{name}: part names must be unique and non-empty")
            for use in obj.uses:
                if use.function not in self.functions:
                    raise ValueError(f"{name}: use of unknown function {use.function!r}")
                unknown = set(use.human_parts + use.free_parts) - set(names)
                if unknown:
                    raise ValueError(f"{name}/{use.function}: unknown parts {sorted(unknown)}")
                if set(use.human_parts) & set(use.free_parts):
                    raise ValueError(f"{name}/{use.function}: a part cannot be held and free at once")
        for noun, hypernym in self.nouns.items():
            if self._hypernym_class(noun) is None:  # (a cycle raises there)
                raise ValueError(f"nouns: {noun!r} -> {hypernym!r} leads to no object class")
        return self

    # ---- leave-one-class-out ------------------------------------------------------------------------

    def without(self, classes: Iterable[str]) -> KnowledgeTable:
        """This table with the object classes ``classes`` removed: their entries, so their names
        and synonyms, their parts' shape priors and their uses, and every noun whose hypernyms lead
        to them ("cleaver" with the knife). A name of a left-out class then resolves to nothing
        (``resolve_object`` answers ``None``), never to a neighbour. Unknown class names are an
        error (a typo would silently leave nothing out)."""
        gone = set(classes)
        unknown = gone - set(self.objects)
        if unknown:
            raise ValueError(f"cannot leave out unknown classes {sorted(unknown)}; known: {', '.join(self.objects)}")
        if not gone:
            return self
        kept = {k: v for k, v in self.objects.items() if k not in gone}
        nouns = {n: h for n, h in self.nouns.items() if self._hypernym_class(n) not in gone}
        return self.model_copy(update={"objects": kept, "nouns": nouns})

    # ---- look-ups -----------------------------------------------------------------------------------

    def resolve_object(self, text: str) -> Resolved | None:
        """The object class ``text`` names, or ``None``: by one of the class's names, where the head
        noun decides ("paring knife" -> knife, "fish slice" -> spatula, "knife block" -> none), else
        by a kind of it (``nouns``: "cleaver" -> knife) at :data:`HYPERNYM_FACTOR`."""
        text_tokens = name_tokens(text)
        best = _best_name(((key, n) for key, obj in self.objects.items() for n in [key, *obj.names]), text_tokens)
        if best is not None:
            return best
        kind = _best_name(((n, n) for n in self.nouns), text_tokens)
        if kind is None:
            return None
        cls = self._hypernym_class(kind.key)
        return Resolved(cls, round(kind.score * HYPERNYM_FACTOR, 3)) if cls else None

    def _hypernym_class(self, noun: str) -> str | None:
        """The class the noun's hypernyms lead to (``thermos -> flask -> bottle``), or ``None``."""
        seen: list[str] = []
        while noun not in self.objects:
            if noun in seen:
                raise ValueError(f"nouns: the hypernyms of {seen[0]!r} run in a circle: {' -> '.join(seen)}")
            seen.append(noun)
            owner = next((k for k, o in self.objects.items() if noun in o.names), None)
            if owner is not None:
                return owner
            if noun not in self.nouns:
                return None
            noun = self.nouns[noun]
        return noun

    def read_task(self, text: str, object_class: str | None = None) -> TaskReading:
        """What ``text`` asks of the object (see :func:`database.lexicon.read_function`), and the
        part of ``object_class`` it names as doing the work ("with the end of the handle")."""
        functions = self._function_words
        obj = self.objects.get(object_class) if object_class else None
        if obj is None:
            reading = read_function(functions, text)
            return TaskReading(reading.function, reading.score, reading.cue) if reading else TaskReading(None, 0.0, "")
        # the object's own one-word names are not the task's verb ("stir, with the spoon"), unless
        # nothing else is ("hammer", of a hammer)
        own = frozenset(t[0] for n in [object_class, *obj.names] if len(t := tokens(n)) == 1)
        reading = (read_function(functions, text, obj.affordances, own)
                   or read_function(functions, text, obj.affordances))
        working = next((p for inst in instrument_phrases(text) if (p := self._named_part(object_class, inst))), None)
        if reading is None:
            return TaskReading(None, 0.0, "", working)
        return TaskReading(reading.function, reading.score, reading.cue, working)

    def resolve_task(self, text: str) -> Resolved | None:
        """The function ``text`` asks for (``"stir the soup" -> stir``), or ``None``. Remembered per
        text (up to :data:`RESOLVED_TASKS_KEPT`): a match reads every exemplar's task, ~0.8 ms each."""
        memo = self._resolved_tasks
        if text not in memo:
            if len(memo) >= RESOLVED_TASKS_KEPT:
                memo.clear()
            reading = self.read_task(text)
            memo[text] = Resolved(reading.function, reading.score) if reading.function else None
        return memo[text]

    @cached_property
    def _resolved_tasks(self) -> dict[str, Resolved | None]:
        return {}

    @cached_property
    def _function_words(self) -> list[FunctionWords]:
        return [FunctionWords(k, tuple(f.verbs), tuple(f.patients), tuple(f.acts)) for k, f in self.functions.items()]

    def _named_part(self, object_class: str, phrase: Instrument) -> str | None:
        """The part of ``object_class`` a phrase names, innermost segment first: "the end of the
        handle" -> handle, "its bottom" -> body (a feature of a bottle's body)."""
        obj = self.objects[object_class]
        for segment in reversed(phrase.segments):
            label = " ".join(segment)
            part = self.canonical_part(label, obj.part_names)
            if part is None:
                last = tokens(label)[-1:]
                part = next((p.name for p in obj.parts if last and any(tokens(f)[-1:] == last for f in p.features)),
                            None)
            if part is not None:
                return part
        return None

    def canonical_part(self, name: str, candidates: list[str]) -> str | None:
        """The name in ``candidates`` that ``name`` means (``"handle end" -> handle``,
        ``"cap" -> neck``), or ``None``."""
        name_tokens_ = tokens(name)
        if not name_tokens_:
            return None
        by_tokens = {tokens(c): c for c in candidates}
        if name_tokens_ in by_tokens:
            return by_tokens[name_tokens_]
        for canonical, synonyms in self.part_synonyms.items():
            if canonical in candidates and name_tokens_ in {tokens(s) for s in synonyms}:
                return canonical
        # a multi-word label that contains a candidate's name: "blade tip" -> blade
        for cand_tokens, cand in by_tokens.items():
            if cand_tokens and set(cand_tokens) <= set(name_tokens_):
                return cand
        return None

    def part_info(self, object_class: str | None, name: str) -> PartInfo | None:
        """What the table knows of part ``name``: the object's own entry, else the generic one."""
        if object_class in self.objects:
            obj = self.objects[object_class]
            own = self.canonical_part(name, obj.part_names)
            if own is not None:
                return obj.part(own)
        generic = self.canonical_part(name, list(self.generic_parts))
        return self.generic_parts[generic].model_copy(update={"name": generic}) if generic else None

    def task_similarity(self, a: str, b: str) -> float:
        """1 for the same function, else the tag overlap (Jaccard) scaled by :data:`RELATED_CAP`."""
        return 1.0 if a == b else RELATED_CAP * jaccard(self.functions[a].tags, self.functions[b].tags)

    def object_similarity(self, a: str, b: str) -> float:
        """1 for the same class, else the tag overlap (Jaccard) scaled by :data:`RELATED_CAP`."""
        return 1.0 if a == b else RELATED_CAP * jaccard(self.objects[a].tags, self.objects[b].tags)


def _best_name(candidates: Iterable[tuple[str, str]], text: tuple[str, ...]) -> Resolved | None:
    """The candidate name that best names ``text`` (head noun first, see :func:`head_match`);
    ties go to the longer name."""
    best: tuple[float, int, str] | None = None
    for key, name in candidates:
        phrase = name_tokens(name)
        score = head_match(phrase, text)
        rank = (score, len(phrase), key)
        if score >= MIN_NAME_SCORE and (best is None or rank[:2] > best[:2]):
            best = rank
    return Resolved(best[2], round(best[0], 3)) if best else None


@lru_cache(maxsize=4)
def _load(path: Path, mtime_ns: int) -> tuple[KnowledgeTable, str]:
    raw = path.read_bytes()
    return KnowledgeTable.model_validate(json.loads(raw)), hashlib.sha256(raw).hexdigest()[:12]


def load_knowledge(path: Path | str | None = None,
                   exclude_classes: Iterable[str] = ()) -> tuple[KnowledgeTable, str]:
    """The validated table at ``path`` (default: the bundled one) less the object classes
    ``exclude_classes`` (see :meth:`KnowledgeTable.without`), and its content hash (12 hex; it
    names the left-out classes too, so answers cached with and without them never mix).

    Raises ``FileNotFoundError``, ``pydantic.ValidationError`` or ``ValueError`` (an unknown class to
    leave out); cached until the file changes.
    """
    p = Path(path) if path else DEFAULT_PATH
    table, digest = _load(p.resolve(), p.stat().st_mtime_ns)
    gone = sorted(set(exclude_classes))
    if not gone:
        return table, digest
    return table.without(gone), hashlib.sha256(f"{digest} without {','.join(gone)}".encode()).hexdigest()[:12]
