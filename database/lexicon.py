"""Reading words: stems, phrases found in order, the head noun of a name, the phrase that names the
part doing the work, and which function a task asks of an object.

The words themselves are data of the knowledge table (``database/knowledge.json``: ``functions``
groups verbs and the things they are done to by what the task needs the working part to do;
``nouns`` maps kinds of objects to their hypernym). This module only reads text against them.

Why a curated lexicon and not WordNet: no package of the registry that installs here ships WordNet's
data in a well-kept form (``nltk`` and ``wn`` download their corpora at run time, which this project
may not do; the packages that bundle it are single-author snapshots or only say whether a word
exists), and WordNet's verb hierarchy does not say what a tool's part must do: "twirl" is a kind of
"turn", not of eating with a fork's tines, "scrub" a kind of "rub", not of brushing with bristles.
A task-to-affordance map is needed either way, so the lexicon is organised by function, a few dozen
verbs each, small enough to read and to keep onboard.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache

_STOPWORDS = frozenset({
    "a", "an", "the", "to", "of", "for", "and", "or", "with", "in", "on", "at", "by", "from",
    "into", "it", "its", "this", "that", "these", "those", "my", "your", "our", "me", "i", "we",
    "you", "he", "she", "they", "them", "some", "any", "please", "so", "can", "could", "will",
    "would", "want", "wants", "need", "needs", "going", "gonna", "like", "use", "using", "used",
    "as", "be", "is", "am", "are", "was", "hand", "give", "pass", "let", "lets", "just", "then",
})
#: Stop words that are a verb's particle in a phrase of the lexicon ("drive in", "dig in", "carry on"):
#: read in tasks and phrases alike, so "drive a screw" does not hold "drive in".
_PARTICLES = frozenset({"in", "on"})
#: Words that introduce the part doing the work: "with its bottom", "using the tip".
INSTRUMENT_WORDS = frozenset({"with", "using", "via"})
#: Words that end such a phrase (the next clause or a place).
_PHRASE_END = frozenset({"with", "using", "via", "to", "into", "onto", "in", "on", "off", "from", "for", "and",
                         "then", "so", "while", "under", "over", "out", "up", "down", "through", "at", "by",
                         "until", "like", "instead"})
_DETERMINERS = frozenset({"the", "a", "an", "its", "his", "her", "their", "my", "your", "our", "this", "that"})
#: Measure words whose noun comes after "of": "pair of scissors" names scissors, "cup of tea" a cup.
_MEASURE_WORDS = frozenset({"pair", "set", "kind", "sort", "type", "piece", "bunch"})
#: Where an object's name ends: "knife with a wooden handle", "spoon for stirring".
_NAME_END = frozenset({"with", "for", "from", "in", "on", "that", "which", "to", "by", "at"})

_TOKEN = re.compile(r"[a-z0-9]+")


# --------------------------------------------------------------------------------------------------
# words
# --------------------------------------------------------------------------------------------------


@lru_cache(maxsize=16384)
def stem(word: str) -> str:
    """A light English stemmer that maps a verb's forms together: ``stirring -> stir``,
    ``dicing, diced, dice -> dic``, ``fried -> fry``, ``hammered -> hammer``, ``knives -> knive``."""
    if word.endswith("ied") and len(word) > 4:
        return word[:-3] + "y"
    for suffix in ("ing", "ed"):
        if word.endswith(suffix) and len(word) - len(suffix) >= 3 and not word.endswith("eed"):
            word = word[: -len(suffix)]
            if len(word) >= 4 and word[-1] == word[-2] and word[-1] not in "ls":
                word = word[:-1]
            return word
    if word.endswith("ies") and len(word) > 4:
        return word[:-3] + "y"
    if word.endswith("es") and len(word) > 4 and (word[-3] in "sxz" or word[-4:-2] in ("ch", "sh")):
        return word[:-2]
    if word.endswith("s") and not word.endswith("ss") and len(word) > 3:
        word = word[:-1]
    # a silent final e goes, so that "dice" meets "diced" and "dicing"
    if word.endswith("e") and len(word) >= 4 and word[-2] not in "aeiouy":
        word = word[:-1]
    return word


def words(text: str) -> tuple[str, ...]:
    """Lower-case words of ``text``, stop words kept."""
    return tuple(_TOKEN.findall(text.lower()))


@lru_cache(maxsize=8192)
def tokens(text: str) -> tuple[str, ...]:
    """Stemmed content words of ``text``."""
    return tuple(stem(t) for t in words(text) if t not in _STOPWORDS)


@lru_cache(maxsize=65536)
def token_similarity(a: str, b: str) -> float:
    """1 for the same stem, the spelling similarity of two long stems that differ by a typo, else 0
    (a typo keeps the first letter: "flipper" is not a misspelt "clipper")."""
    if a == b:
        return 1.0
    if min(len(a), len(b)) < 5 or a[0] != b[0]:
        return 0.0
    ratio = difflib.SequenceMatcher(None, a, b).ratio()
    return ratio if ratio >= 0.85 else 0.0


def phrase_score(phrase: tuple[str, ...], text: tuple[str, ...]) -> float:
    """How well ``text`` covers ``phrase`` (both token tuples), in [0, 1]."""
    if not phrase or not text:
        return 0.0
    return sum(max(token_similarity(p, t) for t in text) for p in phrase) / len(phrase)


@dataclass(frozen=True)
class Hit:
    """Where a phrase was found: the position of its first word, its length in words, how well."""

    position: int
    length: int
    score: float


def find_phrase(phrase: tuple[str, ...], text: Sequence[str], max_gap: int = 3) -> Hit | None:
    """The earliest occurrence of the stems ``phrase`` in ``text`` in order, each within ``max_gap``
    words of the one before ("turn the burgers over" holds "turn over"), or ``None``."""
    if not phrase:
        return None
    for start, word in enumerate(text):
        first = token_similarity(phrase[0], word)
        if not first:
            continue
        sims, at = [first], start
        for p in phrase[1:]:
            nxt = next(((j, s) for j in range(at + 1, min(len(text), at + 2 + max_gap))
                        if (s := token_similarity(p, text[j]))), None)
            if nxt is None:
                break
            at, s = nxt
            sims.append(s)
        if len(sims) == len(phrase):
            return Hit(start, len(phrase), sum(sims) / len(sims))
    return None


# --------------------------------------------------------------------------------------------------
# names and phrases
# --------------------------------------------------------------------------------------------------


@lru_cache(maxsize=8192)
def name_tokens(name: str) -> tuple[str, ...]:
    """The stems of an object's name up to its head noun: "a pair of scissors" -> (scissor,),
    "paring knife with a wooden handle" -> (par, knife), "cup of tea" -> (cup,)."""
    ws = list(words(name))
    cut = next((i for i, w in enumerate(ws) if w in _NAME_END and i > 0), len(ws))
    ws = ws[:cut]
    if "of" in ws:
        i = ws.index("of")
        before = [w for w in ws[:i] if w not in _STOPWORDS]
        ws = ws[i + 1:] if not before or before[-1] in _MEASURE_WORDS else ws[:i]
    return tuple(stem(w) for w in ws if w not in _STOPWORDS)


def head_match(name: tuple[str, ...], text: tuple[str, ...]) -> float:
    """How well the name stems ``name`` name the thing ``text`` (name stems, head noun last) names:
    the head nouns must agree and the name's other words be in the text; 0 otherwise."""
    if not name or not text:
        return 0.0
    head = token_similarity(name[-1], text[-1])
    if not head:
        return 0.0
    rest = [max((token_similarity(w, t) for t in text[:-1]), default=0.0) for w in name[:-1]]
    return 0.0 if any(s == 0.0 for s in rest) else (head + sum(rest)) / len(name)


@dataclass(frozen=True)
class Instrument:
    """A phrase naming what does the work ("with the end of the handle"): its words split at
    "of", innermost last (``(("end",), ("handle",))``), and the word positions it covers."""

    segments: tuple[tuple[str, ...], ...]
    span: range


def instrument_phrases(text: str) -> list[Instrument]:
    """The noun phrases after "with" / "using" in ``text``: "lever the lid up with the end of the
    handle" -> one, segments ``(("end",), ("handle",))``."""
    ws = words(text)
    out = []
    for i, w in enumerate(ws):
        if w not in INSTRUMENT_WORDS:
            continue
        end = next((j for j in range(i + 1, len(ws)) if ws[j] in _PHRASE_END and ws[j] != "of"), len(ws))
        phrase = [x for x in ws[i + 1:end] if x not in _DETERMINERS]
        segments, current = [], []
        for x in phrase:
            if x == "of":
                segments.append(tuple(current))
                current = []
            else:
                current.append(x)
        segments.append(tuple(current))
        segments = [s for s in segments if s]
        if segments:
            out.append(Instrument(tuple(segments), range(i, end)))
    return out


# --------------------------------------------------------------------------------------------------
# the function a task asks for
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FunctionWords:
    """One function of the lexicon: its name, its verbs and the things it is done to (phrases), and
    the affordances (``acts``) it needs of the working part."""

    name: str
    verbs: tuple[str, ...]
    patients: tuple[str, ...]
    acts: tuple[str, ...]


@dataclass(frozen=True)
class Reading:
    """What a task asks for: the function, how surely (1 = its verb, less for a typo or when only
    the thing acted on told it), and the words that told it."""

    function: str
    score: float
    cue: str


#: Weight of a reading from the thing acted on alone ("have a cup of tea": tea -> drink).
PATIENT_WEIGHT = 0.8


def read_function(functions: Iterable[FunctionWords], text: str, afforded: frozenset[str] = frozenset(),
                  ignore: frozenset[str] = frozenset()) -> Reading | None:
    """The function ``text`` asks for, or ``None``.

    The verb decides: the earliest verb of any function (a longer phrase first: "turn over" is
    flipping, "turn" alone turning); where two functions share it ("tighten" a screw or a nut) the
    one whose things-acted-on the text names, then one that a part of the object affords
    (``afforded``: the object's affordances), then the lexicon's order. Without a known verb the
    thing acted on decides, at :data:`PATIENT_WEIGHT`. Words in a phrase naming the working part
    ("with the back of the handle") and the stems ``ignore`` (the object's own name) are not read.
    """
    ws = words(text)
    hidden = {i for inst in instrument_phrases(text) for i in inst.span}
    content = tuple(stem(w) for i, w in enumerate(ws) if (w not in _STOPWORDS or w in _PARTICLES)
                    and i not in hidden and stem(w) not in ignore)
    best: tuple[tuple, Reading] | None = None
    for order, f in enumerate(functions):
        verb = _best_hit(f.verbs, content, key=lambda h: (-h.position, h.length, h.score))
        patient = _best_hit(f.patients, content, key=lambda h: (h.score, h.length, -h.position))
        fits = bool(set(f.acts) & afforded)
        if verb is not None:
            hit, phrase = verb
            rank = (1, -hit.position, hit.length, patient is not None, fits, -order)
            reading = Reading(f.name, round(hit.score, 3), f"the verb {phrase!r}")
        elif patient is not None:
            hit, phrase = patient
            rank = (0, hit.score, hit.length, fits, -hit.position, -order)
            reading = Reading(f.name, round(PATIENT_WEIGHT * hit.score, 3), f"{phrase!r}, what it is done to")
        else:
            continue
        if best is None or rank > best[0]:
            best = (rank, reading)
    return best[1] if best else None


def _best_hit(phrases: Iterable[str], content: tuple[str, ...], key) -> tuple[Hit, str] | None:
    initials = {w[0] for w in content}  # a match, typo or not, keeps the first letter
    hits = [(h, p) for p in phrases if (t := _phrase_tokens(p)) and t[0][0] in initials
            and (h := find_phrase(t, content)) is not None]
    return max(hits, key=lambda hp: key(hp[0])) if hits else None


@lru_cache(maxsize=8192)
def _phrase_tokens(phrase: str) -> tuple[str, ...]:
    """Stemmed content words of a lexicon phrase, its particles kept (see :data:`_PARTICLES`)."""
    return tuple(stem(w) for w in words(phrase) if w not in _STOPWORDS or w in _PARTICLES)
