"""The knowledge table of the offline reasoner (``database/knowledge.json``) and its look-ups.

The table lists tools, their parts in order along the principal axis, what each part does and
affords, which part a person holds for which task, per-part shape priors, a task vocabulary with
phrases and tags, and part-name synonyms. Look-ups are lexical: lower-case, light stemming, stop
words dropped, typo-tolerant token matching; no embeddings, so the onboard footprint stays small.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, model_validator

DEFAULT_PATH = Path(__file__).with_name("knowledge.json")

#: Similarity of two different tasks (or object classes) with identical tags: below a same-class match.
RELATED_CAP = 0.8
#: Shape features a prior may constrain (see the table's ``about``).
SHAPE_FEATURES = ("width_rel", "flatness", "width_to_length", "off_axis_rel", "length_frac")

_STOPWORDS = frozenset({
    "a", "an", "the", "to", "of", "for", "and", "or", "with", "in", "on", "at", "by", "from",
    "into", "it", "its", "this", "that", "these", "those", "my", "your", "our", "me", "i", "we",
    "you", "he", "she", "they", "them", "some", "any", "please", "so", "can", "could", "will",
    "would", "want", "wants", "need", "needs", "going", "gonna", "like", "use", "using", "used",
    "as", "be", "is", "am", "are", "was", "hand", "give", "pass", "let", "lets", "just", "then",
})

_TOKEN = re.compile(r"[a-z0-9]+")


# --------------------------------------------------------------------------------------------------
# text
# --------------------------------------------------------------------------------------------------


def stem(word: str) -> str:
    """A light English stemmer: ``stirring -> stir``, ``hammered -> hammer``, ``knives -> knive``."""
    for suffix in ("ing", "ed"):
        if word.endswith(suffix) and len(word) - len(suffix) >= 3:
            word = word[: -len(suffix)]
            if len(word) >= 4 and word[-1] == word[-2] and word[-1] not in "ls":
                word = word[:-1]
            return word
    if word.endswith("ies") and len(word) > 4:
        return word[:-3] + "y"
    if word.endswith("es") and len(word) > 4 and (word[-3] in "sxz" or word[-4:-2] in ("ch", "sh")):
        return word[:-2]
    if word.endswith("s") and not word.endswith("ss") and len(word) > 3:
        return word[:-1]
    return word


@lru_cache(maxsize=8192)
def tokens(text: str) -> tuple[str, ...]:
    """Stemmed content words of ``text``."""
    return tuple(stem(t) for t in _TOKEN.findall(text.lower()) if t not in _STOPWORDS)


@lru_cache(maxsize=65536)
def _token_similarity(a: str, b: str) -> float:
    if a == b:
        return 1.0
    if min(len(a), len(b)) < 5:
        return 0.0
    ratio = difflib.SequenceMatcher(None, a, b).ratio()
    return ratio if ratio >= 0.85 else 0.0


def phrase_score(phrase: tuple[str, ...], text: tuple[str, ...]) -> float:
    """How well ``text`` covers ``phrase`` (both token tuples), in [0, 1]."""
    if not phrase or not text:
        return 0.0
    return sum(max(_token_similarity(p, t) for t in text) for p in phrase) / len(phrase)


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
    """One part: what it does, what it affords (task acts it can perform) and its shape prior."""

    name: str = ""
    function: str
    affords: list[str]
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
    """How a person uses an object for a task: the part(s) held and the part(s) kept free."""

    task: str
    human_parts: list[str] = Field(min_length=1)
    free_parts: list[str] = Field(min_length=1)
    how: str
    rationale: str


class ObjectInfo(_Model):
    names: list[str] = Field(min_length=1)
    tags: list[str]
    #: Parts in order along the principal axis.
    parts: list[PartInfo] = Field(min_length=1)
    uses: list[Use] = []

    @property
    def part_names(self) -> list[str]:
        return [p.name for p in self.parts]

    def part(self, name: str) -> PartInfo:
        return next(p for p in self.parts if p.name == name)

    def use(self, task: str) -> Use | None:
        return next((u for u in self.uses if u.task == task), None)


class TaskInfo(_Model):
    phrases: list[str] = Field(min_length=1)
    tags: list[str]
    #: Affordances the working part must offer (``hammer`` needs a part that affords ``strike``).
    acts: list[str] = Field(min_length=1)


@dataclass(frozen=True)
class Resolved:
    """A look-up result: the table's key and how well the text matched it, in (0, 1]."""

    key: str
    score: float


class KnowledgeTable(_Model):
    version: int
    about: str = ""
    tasks: dict[str, TaskInfo]
    generic_parts: dict[str, PartInfo]
    part_synonyms: dict[str, list[str]]
    objects: dict[str, ObjectInfo]

    @model_validator(mode="after")
    def _check_references(self) -> KnowledgeTable:
        for name, obj in self.objects.items():
            names = obj.part_names
            if len(set(names)) != len(names) or not all(names):
                raise ValueError(f"{name}: part names must be unique and non-empty")
            for use in obj.uses:
                if use.task not in self.tasks:
                    raise ValueError(f"{name}: use of unknown task {use.task!r}")
                unknown = set(use.human_parts + use.free_parts) - set(names)
                if unknown:
                    raise ValueError(f"{name}/{use.task}: unknown parts {sorted(unknown)}")
                if set(use.human_parts) & set(use.free_parts):
                    raise ValueError(f"{name}/{use.task}: a part cannot be held and free at once")
        return self

    # ---- leave-one-class-out ------------------------------------------------------------------------

    def without(self, classes: Iterable[str]) -> KnowledgeTable:
        """This table with the object classes ``classes`` removed: their entries, so their names
        and synonyms, their parts' shape priors and their uses. A name of a left-out class then
        resolves to nothing (``resolve_object`` answers ``None``), never to a neighbour. Unknown
        class names are an error (a typo would silently leave nothing out)."""
        gone = set(classes)
        unknown = gone - set(self.objects)
        if unknown:
            raise ValueError(f"cannot leave out unknown classes {sorted(unknown)}; known: {', '.join(self.objects)}")
        if not gone:
            return self
        return self.model_copy(update={"objects": {k: v for k, v in self.objects.items() if k not in gone}})

    # ---- look-ups -----------------------------------------------------------------------------------

    def resolve_object(self, text: str, min_score: float = 0.85) -> Resolved | None:
        """The object class ``text`` names (``"wooden spoon" -> spoon``), or ``None``."""
        return _best(((key, n) for key, obj in self.objects.items() for n in [key, *obj.names]),
                     tokens(text), min_score)

    def resolve_task(self, text: str, min_score: float = 0.6) -> Resolved | None:
        """The task ``text`` describes (``"stir the soup" -> stir``), or ``None``."""
        return _best(((key, p) for key, t in self.tasks.items() for p in [key, *t.phrases]),
                     tokens(text), min_score)

    def canonical_part(self, name: str, candidates: list[str]) -> str | None:
        """The name in ``candidates`` that ``name`` means (``"handle end" -> handle``,
        ``"cap" -> neck``), or ``None``."""
        name_tokens = tokens(name)
        if not name_tokens:
            return None
        by_tokens = {tokens(c): c for c in candidates}
        if name_tokens in by_tokens:
            return by_tokens[name_tokens]
        for canonical, synonyms in self.part_synonyms.items():
            if canonical in candidates and name_tokens in {tokens(s) for s in synonyms}:
                return canonical
        # a multi-word label that contains a candidate's name: "blade tip" -> blade
        for cand_tokens, cand in by_tokens.items():
            if cand_tokens and set(cand_tokens) <= set(name_tokens):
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
        """1 for the same task, else the tag overlap (Jaccard) scaled by :data:`RELATED_CAP`."""
        return 1.0 if a == b else RELATED_CAP * jaccard(self.tasks[a].tags, self.tasks[b].tags)

    def object_similarity(self, a: str, b: str) -> float:
        """1 for the same class, else the tag overlap (Jaccard) scaled by :data:`RELATED_CAP`."""
        return 1.0 if a == b else RELATED_CAP * jaccard(self.objects[a].tags, self.objects[b].tags)


def _best(candidates, text: tuple[str, ...], min_score: float) -> Resolved | None:
    """The best-covered candidate phrase; ties go to the longer phrase."""
    best: tuple[float, int, str] | None = None
    for key, phrase in candidates:
        phrase_tokens = tokens(phrase)
        score = phrase_score(phrase_tokens, text)
        rank = (score, len(phrase_tokens), key)
        if score >= min_score and (best is None or rank[:2] > best[:2]):
            best = rank
    return Resolved(best[2], best[0]) if best else None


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
