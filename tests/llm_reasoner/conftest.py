from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from shared.wire.common import Region
from shared.wire.reasoner import ExemplarSummary
from tests.llm_reasoner.fake_llm import FakeLLMServer

#: The paper's compact exemplar library (Sec. 4.2), as summaries.
LIBRARY = [
    ExemplarSummary(id="mug-drink", object_class="mug", task="drink", part_names=["body", "handle"],
                    human_parts=["handle"]),
    ExemplarSummary(id="hammer-hammer", object_class="hammer", task="hammer", part_names=["handle", "head"],
                    human_parts=["handle"]),
    ExemplarSummary(id="pan-cook", object_class="pan", task="cook", part_names=["handle", "body"],
                    human_parts=["handle"]),
    ExemplarSummary(id="bottle-drink", object_class="bottle", task="drink", part_names=["body", "neck"],
                    human_parts=["body"]),
]


def profile_regions(profile: list[tuple[float, float, float]], *, reverse: bool = False,
                    origin: tuple[float, float, float] = (0.4, 0.1, 0.05)) -> tuple[list[Region], float]:
    """Regions of a tool laid along world x from a profile ``[(length_m, width_m, thickness_m), ...]``
    (one region per entry, in order); point counts grow with the cross-section area.
    Returns the regions (indexed in axial order) and the object's length."""
    if reverse:
        profile = profile[::-1]
    length = sum(p[0] for p in profile)
    regions, start, first = [], -length / 2, 0
    counts = [max(5, int(4e5 * p[0] * p[1])) for p in profile]
    for i, ((seg, width, thick), n) in enumerate(zip(profile, counts, strict=True)):
        centre = np.array(origin) + np.array([start + seg / 2, 0.0, 0.0])
        regions.append(Region(index=i, centre_world=centre, point_indices=np.arange(first, first + n, dtype=np.int32),
                              axial_start_m=start, axial_end_m=start + seg, width_m=width, thickness_m=thick,
                              off_axis_m=0.002, point_fraction=n / sum(counts)))
        start += seg
        first += n
    return regions, length


def uniform(n: int, length: float, width: float, thickness: float) -> list[tuple[float, float, float]]:
    return [(length / n, width, thickness)] * n


#: Cross-section profiles (handle end first) of the paper's tools, realistic dimensions in metres.
PROFILES: dict[str, tuple[list[tuple[float, float, float]], list[str]]] = {
    "hammer": (uniform(7, 0.26, 0.032, 0.024) + uniform(1, 0.035, 0.11, 0.03), ["handle"] * 7 + ["head"]),
    "screwdriver": (uniform(4, 0.10, 0.032, 0.032) + uniform(4, 0.12, 0.007, 0.007), ["handle"] * 4 + ["shaft"] * 4),
    "spoon": (uniform(5, 0.12, 0.012, 0.004) + uniform(3, 0.06, 0.040, 0.012), ["handle"] * 5 + ["bowl"] * 3),
    "knife": (uniform(4, 0.10, 0.022, 0.016) + uniform(5, 0.14, 0.026, 0.002), ["handle"] * 4 + ["blade"] * 5),
    "pan": (uniform(4, 0.20, 0.030, 0.015) + uniform(5, 0.25, 0.25, 0.05), ["handle"] * 4 + ["body"] * 5),
    "bottle": (uniform(6, 0.18, 0.075, 0.075) + uniform(2, 0.07, 0.028, 0.028), ["body"] * 6 + ["neck"] * 2),
}


@pytest.fixture
def fake_llm() -> Iterator[FakeLLMServer]:
    with FakeLLMServer() as server:
        yield server
