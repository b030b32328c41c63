"""Candidate object clusters: their size, shape and colour, and the choice of the queried one.

The cues are the ones a person (or the reasoner) would use to tell objects on a table apart:
how long, wide and thick the object is, and a colour named in the query ("the red mug").
"""

from __future__ import annotations

import colorsys
import re
from dataclasses import dataclass

import numpy as np

from services.perception.frames import FrameView
from services.perception.plane import SupportPlane
from shared.scene import transform_points
from shared.wire.perception import Candidate


@dataclass(frozen=True)
class ShapePrior:
    """Typical extents of a class (metres), largest first: length, width, thickness."""

    length_m: tuple[float, float]
    width_m: tuple[float, float]
    thickness_m: tuple[float, float]


#: Typical sizes of the tool classes of the database and of everyday handover objects.
SHAPE_PRIORS: dict[str, ShapePrior] = {
    "mug": ShapePrior((0.07, 0.16), (0.06, 0.12), (0.05, 0.12)),
    "cup": ShapePrior((0.06, 0.14), (0.05, 0.11), (0.04, 0.11)),
    "bowl": ShapePrior((0.10, 0.28), (0.10, 0.28), (0.04, 0.12)),
    "pitcher": ShapePrior((0.15, 0.30), (0.10, 0.22), (0.08, 0.20)),
    "bottle": ShapePrior((0.12, 0.35), (0.04, 0.12), (0.04, 0.12)),
    "wine glass": ShapePrior((0.12, 0.26), (0.05, 0.11), (0.05, 0.11)),
    "pan": ShapePrior((0.25, 0.60), (0.15, 0.32), (0.03, 0.12)),
    "hammer": ShapePrior((0.20, 0.45), (0.06, 0.16), (0.02, 0.06)),
    "knife": ShapePrior((0.15, 0.38), (0.012, 0.05), (0.004, 0.03)),
    "screwdriver": ShapePrior((0.10, 0.32), (0.015, 0.045), (0.012, 0.04)),
    "scissors": ShapePrior((0.10, 0.28), (0.04, 0.12), (0.006, 0.03)),
    "spoon": ShapePrior((0.10, 0.25), (0.02, 0.06), (0.005, 0.035)),
    "fork": ShapePrior((0.12, 0.25), (0.015, 0.04), (0.005, 0.03)),
    "ladle": ShapePrior((0.23, 0.40), (0.06, 0.12), (0.03, 0.10)),
    "spatula": ShapePrior((0.20, 0.40), (0.04, 0.10), (0.005, 0.04)),
    "wrench": ShapePrior((0.10, 0.40), (0.025, 0.08), (0.005, 0.025)),
    "flashlight": ShapePrior((0.10, 0.32), (0.025, 0.06), (0.025, 0.06)),
    "toothbrush": ShapePrior((0.14, 0.24), (0.01, 0.03), (0.01, 0.03)),
    "drill": ShapePrior((0.15, 0.32), (0.05, 0.25), (0.05, 0.25)),
}

#: Colour names and their hue (degrees); the achromatic ones are told by value and saturation.
HUES_DEG: dict[str, float] = {"red": 0, "orange": 30, "yellow": 58, "green": 120, "cyan": 180,
                              "blue": 225, "purple": 275, "pink": 325}
ACHROMATIC = ("black", "grey", "white")
_SYNONYMS = {"gray": "grey", "violet": "purple", "magenta": "pink", "teal": "cyan", "turquoise": "cyan"}

#: Score margin under which two candidates count as indistinguishable by the query.
AMBIGUITY_MARGIN = 1.0


def colour_name(rgb: np.ndarray | list[float]) -> str:
    """Name of an RGB colour in [0, 1] (one of :data:`HUES_DEG` or :data:`ACHROMATIC`)."""
    h, s, v = colorsys.rgb_to_hsv(*(float(c) for c in rgb))
    if v < 0.2:
        return "black"
    if s < 0.25:
        return "white" if v > 0.75 else "grey"
    hue = h * 360
    return min(HUES_DEG, key=lambda name: min(abs(hue - HUES_DEG[name]), 360 - abs(hue - HUES_DEG[name])))


def query_words(text: str) -> list[str]:
    return [_SYNONYMS.get(w, w) for w in re.findall(r"[a-z]+", text.lower())]


def shape_prior(object_name: str) -> tuple[str, ShapePrior] | None:
    """The prior of the first known class named in ``object_name`` ("frying pan" -> pan)."""
    text = " ".join(query_words(object_name))
    for name, prior in SHAPE_PRIORS.items():
        if re.search(rf"\b{name}s?\b", text):
            return name, prior
    return None


def summarise(view: FrameView, rows: np.ndarray, plane: SupportPlane | None, index: int) -> Candidate:
    """Describe the cluster made of the valid pixels ``rows`` (indices into the view's cloud).

    Extents are measured in the table frame when ``plane`` is known (length and width in the
    plane, height above it), else along the cluster's own principal directions.
    """
    points = view.points_camera[rows].astype(np.float64)
    if plane is not None:
        normal = plane.plane[:3]
        heights = plane.heights(points)
        flat = points - np.outer(heights, normal)
        centred = flat - flat.mean(axis=0)
        in_plane = np.linalg.svd(centred, full_matrices=False)[2][:2] if len(points) > 2 else np.eye(3)[:2]
        coords = centred @ in_plane.T
        extents = np.percentile(coords, 99, axis=0) - np.percentile(coords, 1, axis=0)
        length, width = float(extents.max()), float(extents.min())
        height = float(max(np.percentile(heights, 99), 0.0))
    else:
        centred = points - points.mean(axis=0)
        axes = np.linalg.svd(centred, full_matrices=False)[2]
        extents = np.ptp(centred @ axes.T, axis=0)
        length, width, height = (float(e) for e in extents)
    w = view.shape[1]
    rr, cc = np.divmod(view.pixel_index[rows], w)
    mean_rgb = view.colours(rows).mean(axis=0)
    centroid = transform_points(view.T_world_camera, points.mean(axis=0, keepdims=True))[0]
    return Candidate(index=index, n_pixels=len(rows), length_m=length, width_m=width, height_m=height,
                     centroid_world=centroid, mean_rgb=[float(c) for c in mean_rgb],
                     colour_name=colour_name(mean_rgb),
                     bbox_xyxy=[int(cc.min()), int(rr.min()), int(cc.max()) + 1, int(rr.max()) + 1])


def range_penalty(value: float, bounds: tuple[float, float]) -> float:
    """How far ``value`` is from the typical ``bounds`` (lo, hi): 0 at their geometric middle,
    rising to 0.5 at either bound, then one more per factor of two beyond it."""
    lo, hi = bounds
    middle = np.sqrt(lo * hi)
    half_width = np.log2(hi / middle)
    distance = abs(float(np.log2(max(value, 1e-6) / middle)))
    return 0.5 * distance / half_width if distance <= half_width else 0.5 + distance - half_width


@dataclass(frozen=True)
class Choice:
    """The chosen candidate's index, every candidate's score, why, and whether it was a guess."""

    chosen: int
    scores: list[float]
    reason: str
    ambiguous: bool


def choose(candidates: list[Candidate], object_name: str, task_text: str = "") -> Choice:
    """Pick the candidate that best fits the query's size, shape and colour cues.

    Each cue the query allows adds to a candidate's score: a known class, minus
    :func:`range_penalty` of its length and width (twice) and thickness against the class's
    typical extents; a colour word in the name or task, plus or minus two. Ties go to the larger
    cluster. When no cue applies or the best two are within :data:`AMBIGUITY_MARGIN`, the choice
    is marked ambiguous.
    """
    if not candidates:
        raise ValueError("no candidates to choose from")
    prior = shape_prior(object_name)
    words = set(query_words(f"{object_name} {task_text}"))
    colours = [c for c in (*HUES_DEG, *ACHROMATIC) if c in words]
    cues = []
    scores = []
    for c in candidates:
        score = 0.0
        if prior is not None:
            length, width, thickness = sorted((c.length_m, c.width_m, c.height_m), reverse=True)
            score -= 2.0 * range_penalty(length, prior[1].length_m)
            score -= 2.0 * range_penalty(width, prior[1].width_m)
            score -= 1.0 * range_penalty(thickness, prior[1].thickness_m)
        if colours:
            score += 2.0 if c.colour_name in colours else -2.0
        scores.append(score)
    if prior is not None:
        cues.append(f"size and shape of a {prior[0]} ({prior[1].length_m[0]:.2f}-{prior[1].length_m[1]:.2f} m)")
    if colours:
        cues.append(f"colour {'/'.join(colours)}")
    order = sorted(range(len(candidates)), key=lambda i: (-scores[i], -candidates[i].n_pixels))
    best = order[0]
    if len(candidates) == 1:
        return Choice(best, scores, "the only cluster above the table", False)
    margin = scores[best] - scores[order[1]]
    chosen = candidates[best]
    what = (f"#{best} ({chosen.length_m:.2f} m long, {chosen.colour_name}, {chosen.n_pixels} px)")
    if not cues:
        return Choice(best, scores, f"{len(candidates)} candidates and no size or colour cue in "
                      f"'{object_name}': chose the largest, {what}", True)
    ambiguous = margin < AMBIGUITY_MARGIN
    reason = (f"{len(candidates)} candidates, judged by {' and '.join(cues)}: chose {what}, "
              f"score {scores[best]:.1f}, {margin:.1f} above the next")
    if ambiguous:
        reason += "; the cues barely tell them apart"
    return Choice(best, scores, reason, ambiguous)
