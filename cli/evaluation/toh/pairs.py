"""The benchmark's object-task pairs, its settings and its trials (which object, shape and viewpoint).

Each pair names the part the person holds for the task (the ground truth, a part name of the class's
meshes, procedural and real alike); a trial is one rendered scene of one pair, with fixed seeds.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from database.shapes import LabelledMesh

GROUPS: tuple[str, ...] = ("conventional_simple", "conventional_complex", "unconventional")


@dataclass(frozen=True)
class TohPair:
    """An object class, the task sentence, its group and the part the person holds (a part name of
    the class's meshes, procedural and real alike)."""

    object_class: str
    task: str
    group: str
    human_part: str
    why: str = ""

    @property
    def key(self) -> str:
        return f"{self.object_class}/{self.task}"


PAIRS: tuple[TohPair, ...] = (
    TohPair("mug", "drink", "conventional_simple", "handle"),
    TohPair("knife", "cut the bread", "conventional_simple", "handle"),
    TohPair("hammer", "hammer a nail", "conventional_simple", "handle"),
    TohPair("pan", "cook", "conventional_simple", "handle"),
    TohPair("spoon", "stir the soup", "conventional_simple", "handle"),
    TohPair("screwdriver", "tighten a screw", "conventional_simple", "handle"),
    TohPair("bottle", "pour water", "conventional_simple", "body"),
    TohPair("fork", "eat", "conventional_simple", "handle"),
    TohPair("scissors", "cut paper", "conventional_complex", "handles"),
    TohPair("toothbrush", "brush teeth", "conventional_complex", "handle"),
    TohPair("wrench", "tighten a bolt", "conventional_complex", "handle"),
    TohPair("ladle", "serve soup", "conventional_complex", "handle"),
    TohPair("spatula", "flip pancakes", "conventional_complex", "handle"),
    TohPair("flashlight", "look under the bed", "conventional_complex", "body"),
    TohPair("screwdriver", "hammer a nail", "unconventional", "shaft",
            "the person holds the shaft and strikes with the heavy, blunt handle end"),
    TohPair("spoon", "open a jar", "unconventional", "bowl",
            "the person holds the bowl and pries the lid with the narrow handle end"),
    TohPair("toothbrush", "push a pin", "unconventional", "head",
            "the person holds the head and pushes the pin with the blunt handle end"),
    TohPair("wrench", "hammer a nail", "unconventional", "handle",
            "the person holds the handle and strikes with the heavy head"),
    TohPair("knife", "open a jar", "unconventional", "handle",
            "the person holds the handle and pries the lid with the tip of the blade"),
)

#: A few pairs for a quick run (tests, smoke checks): one per group.
QUICK_PAIRS: tuple[str, ...] = ("mug/drink", "wrench/tighten a bolt", "screwdriver/hammer a nail")

#: Shape seeds of the procedural test objects (disjoint from the exemplar library's 1-4).
SHAPE_SEED = 7100


@dataclass(frozen=True)
class TohSettings:
    """Procedural shapes per pair, viewpoints per shape, the real scans, which pairs (keys; empty =
    all), the base seed."""

    shapes_per_pair: int = 2
    views: int = 2
    real: bool = True
    pairs: tuple[str, ...] = ()
    seed: int = 0
    #: Leave-one-class-out: these classes, one at a time, removed from everything the reasoner and
    #: the transfer may use, and only their pairs run (empty: the regular benchmark).
    leave_out: tuple[str, ...] = ()

    def selected(self) -> list[TohPair]:
        unknown = set(self.pairs) - {p.key for p in PAIRS}
        if unknown:
            raise ValueError(f"unknown pairs {sorted(unknown)}; known: {', '.join(p.key for p in PAIRS)}")
        classes = {p.object_class for p in PAIRS}
        if set(self.leave_out) - classes:
            raise ValueError(f"unknown classes {sorted(set(self.leave_out) - classes)}; "
                             f"known: {', '.join(sorted(classes))}")
        return [p for p in PAIRS if (not self.pairs or p.key in self.pairs)
                and (not self.leave_out or p.object_class in self.leave_out)]


def leave_out_classes(names: list[str]) -> tuple[str, ...]:
    """``--leave-out`` arguments: class names, or ``all`` for every class of the benchmark."""
    if "all" in names:
        return tuple(dict.fromkeys(p.object_class for p in PAIRS))
    return tuple(dict.fromkeys(names))


QUICK = TohSettings(shapes_per_pair=1, views=1, real=False, pairs=QUICK_PAIRS)


@dataclass
class Trial:
    """One rendered scene of one pair: the object, where it lies, the camera seed."""

    pair: TohPair
    source: str  # procedural | real
    shape: str
    mesh: LabelledMesh
    view: int
    seed: int


def _real_meshes(data_dir: Path | None) -> dict[str, list[tuple[str, LabelledMesh]]]:
    """Real scans by class (empty when the data folder is absent)."""
    if data_dir is None or not (data_dir / "manifest.json").is_file():
        return {}
    from database.real import load_object, object_ids

    out: dict[str, list[tuple[str, LabelledMesh]]] = {}
    for object_id in object_ids(data_dir):
        o = load_object(object_id, data_dir)
        mesh = LabelledMesh(o.vertices, o.faces, o.part_labels, o.part_names, o.object_class)
        out.setdefault(o.object_class, []).append((o.id, mesh))
    return out


def trials(settings: TohSettings, data_dir: Path | None) -> Iterator[Trial]:
    """Every (pair, shape, viewpoint) of the benchmark, deterministic for the settings."""
    from database.shapes import generate

    real = _real_meshes(data_dir) if settings.real else {}
    shapes: dict[tuple[str, int], LabelledMesh] = {}
    for k, pair in enumerate(settings.selected()):
        objects: list[tuple[str, str, LabelledMesh]] = []
        for i in range(settings.shapes_per_pair):
            key = (pair.object_class, SHAPE_SEED + i)
            if key not in shapes:
                shapes[key] = generate(*key)
            objects.append(("procedural", f"{pair.object_class}_{SHAPE_SEED + i}", shapes[key]))
        objects += [("real", name, mesh) for name, mesh in real.get(pair.object_class, [])
                    if pair.human_part in mesh.part_names]
        for j, (source, name, mesh) in enumerate(objects):
            for view in range(settings.views):
                yield Trial(pair, source, name, mesh, view, seed=int(np.random.default_rng(
                    [settings.seed, k, j, view]).integers(2**31)))

