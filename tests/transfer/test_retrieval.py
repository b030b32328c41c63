"""Retrieval by shape: the signature's invariances on known answers, ranking on generated meshes."""

from __future__ import annotations

import numpy as np
import pytest

from database.exemplars import get_exemplar
from database.shapes import generate
from services.transfer.retrieval import ShapeIndex, confidence, distance, end_distances, signature, similarity
from shared.geometry import axis_angle


def _box_cloud(size_m: tuple[float, float, float], n: int = 2000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.random((n, 3)) - 0.5) * np.asarray(size_m)


def test_signature_ignores_pose_and_point_order():
    cloud = _box_cloud((0.3, 0.05, 0.02))
    R = axis_angle(np.array([0.3, -0.5, 0.8]), 1.1)
    moved = cloud @ R.T + np.array([0.4, -0.2, 0.9])
    a, b = signature(cloud), signature(moved[::-1].copy())
    assert distance(a, b) < 0.15
    assert distance(a, a) == 0.0 and similarity(0.0) == 1.0


def test_signature_tells_sizes_and_proportions_apart():
    rod = signature(_box_cloud((0.3, 0.03, 0.03)))
    bigger_rod = signature(_box_cloud((0.6, 0.06, 0.06), seed=1))
    cube = signature(_box_cloud((0.1, 0.1, 0.1), seed=2))
    same_rod = signature(_box_cloud((0.3, 0.03, 0.03), seed=3))
    assert distance(rod, same_rod) < distance(rod, bigger_rod) < distance(rod, cube)
    # the extents are log metres: doubling every size moves each by log 2
    assert bigger_rod.extents - rod.extents == pytest.approx(np.full(3, np.log(2.0)), abs=0.1)


def test_profile_is_read_from_either_end():
    cloud = _box_cloud((0.3, 0.03, 0.03))
    cloud[cloud[:, 0] > 0.1, 1:] *= 3.0  # a head at +x
    flipped = cloud * np.array([-1.0, 1.0, 1.0])
    assert distance(signature(cloud), signature(flipped)) < 0.15


@pytest.fixture(scope="module")
def index() -> ShapeIndex:
    """The library's four first entries (mug, hammer, pan, bottle)."""
    idx = ShapeIndex()
    for ex in map(get_exemplar, ("mug-drink", "hammer-hammer", "pan-cook", "bottle-drink")):
        idx.add(ex.id, ex.object_class, ex.vertices, ex.faces, ex.part_labels, len(ex.part_names))
    return idx


@pytest.mark.parametrize("cls", ["mug", "hammer", "pan"])
def test_a_new_shape_of_a_class_retrieves_its_class(index: ShapeIndex, cls: str):
    from services.transfer.evaluation import render_partial
    from services.transfer.training import LabelledShape

    m = generate(cls, 7101)
    shape = LabelledShape("q", cls, m.vertices, m.faces, m.part_labels, list(m.part_names))
    points = render_partial(shape, np.random.default_rng(3))[0]
    ranked = index.rank(points)
    assert ranked[0].object_class == cls
    assert [r.distance for r in ranked] == sorted(r.distance for r in ranked)
    left_out = index.rank(points, exclude_classes=[cls.upper()])
    assert cls not in {r.object_class for r in left_out} and len(left_out) == 3
    assert 0.0 < confidence(ranked) <= ranked[0].similarity


def test_a_shape_like_no_exemplar_is_far_from_all(index: ShapeIndex):
    from shared.pipeline import MIN_SHAPE_SIMILARITY

    rng = np.random.default_rng(0)
    ball = rng.normal(size=(3000, 3))
    ball = 0.15 * ball / np.linalg.norm(ball, axis=1, keepdims=True)  # a 30 cm ball's surface
    assert index.rank(ball)[0].similarity < MIN_SHAPE_SIMILARITY
    # but the signature is a coarse judge: a 1 m rod still resembles the hammer well above the threshold
    assert index.rank(_box_cloud((1.0, 0.03, 0.03)))[0].object_class == "hammer"


def _hammer_like(head_at: float, n: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 30 cm rod (label 0) with a head three times as wide (label 1) on its last 10 cm at ``head_at`` x."""
    cloud = _box_cloud((0.3, 0.03, 0.03), n, seed)
    head = cloud[:, 0] * np.sign(head_at) > 0.05
    cloud[head, 1:] *= 3.0
    return cloud, head.astype(np.int64)


def test_the_nearest_view_places_the_exemplars_parts_on_the_query_the_right_way_round():
    from services.transfer.retrieval import Retrieved, part_centres

    view_points, view_labels = _hammer_like(+1.0)
    view = signature(view_points, labels=view_labels, n_parts=2)
    assert view.parts is not None and view.parts.shape == (10, 2) and np.allclose(view.parts.sum(1), 1.0)
    for head_at in (+1.0, -1.0):  # the query lies either way round, moved and turned
        R = axis_angle(np.array([0.2, 0.9, -0.3]), 2.0)
        points = _hammer_like(head_at, seed=4)[0] @ R.T + np.array([0.5, 0.1, 0.8])
        query = signature(points)
        forward, backward = (float(np.abs(query.profile - p).sum()) for p in (view.profile, view.profile[::-1]))
        entry = Retrieved("hammer-like", "hammer", similarity(0.1), 0.1, view, backward < forward)
        centres = part_centres(points, query, entry, ["handle", "head"])
        head_centre = np.array([head_at * 0.1, 0.0, 0.0]) @ R.T + np.array([0.5, 0.1, 0.8])
        assert np.linalg.norm(centres["head"] - head_centre) < 0.03
        assert np.linalg.norm(centres["handle"] - head_centre) > 0.1


def test_a_symmetric_view_does_not_say_which_end_is_which():
    from services.transfer.retrieval import Retrieved, part_centres

    rod = _box_cloud((0.3, 0.03, 0.03))
    labels = (rod[:, 0] > 0).astype(np.int64)  # two halves of one rod: no end can be told apart
    view = signature(rod, labels=labels, n_parts=2)
    query_points = _box_cloud((0.3, 0.03, 0.03), seed=5)
    entry = Retrieved("rod", "rod", 0.9, 0.1, view, False)
    assert part_centres(query_points, signature(query_points), entry, ["a", "b"]) == {}
    assert part_centres(query_points, signature(query_points), Retrieved("rod", "rod", 0.9, 0.1), ["a"]) == {}


def _hammer_entries(distances: dict[str, float], wrong: set[str]) -> tuple[np.ndarray, list, dict[str, list[int]]]:
    """A hammer-like query (head at +x) and one entry per ``distances`` key (class = id) of a
    labelled hammer-like view, read the right way round except the ``wrong`` ones."""
    from services.transfer.retrieval import Retrieved

    view_points, view_labels = _hammer_like(+1.0)
    view = signature(view_points, labels=view_labels, n_parts=2)
    points = _hammer_like(+1.0, seed=4)[0]
    query = signature(points)
    right = bool(np.subtract(*end_distances(query, view)) > 0)  # reversed when the reversed reading is nearer
    ranked = [Retrieved(k, k, similarity(d), d, view, right != (k in wrong)) for k, d in distances.items()]
    return points, sorted(ranked, key=lambda r: r.distance), {k: [0] for k in distances}  # label 0: the handle


def _handle_at_minus_x(points: np.ndarray, entry) -> bool:
    from services.transfer.retrieval import part_centres

    centres = part_centres(points, signature(points), entry, ["handle", "head"])
    return bool(centres["handle"][0] < centres["head"][0])


def test_the_retrieved_exemplars_agree_on_which_end_is_held():
    from services.transfer.retrieval import agree_on_ends, held_end

    # no clear best (all within 1.5x of the best's distance): the similarity-weighted vote turns the odd one round
    points, ranked, held = _hammer_entries({"a": 0.50, "b": 0.55, "c": 0.60}, wrong={"b"})
    query = signature(points)
    assert [_handle_at_minus_x(points, r) for r in ranked] == [True, False, True]
    agreed = agree_on_ends(points, query, ranked, held)
    assert [_handle_at_minus_x(points, r) for r in agreed] == [True, True, True]
    assert len({held_end(points, query, r, [0]) for r in agreed}) == 1 and all(r.agreed for r in agreed)
    # the vote overrules even the most similar where the others, nearly as similar, read the other way
    points, ranked, held = _hammer_entries({"a": 0.50, "b": 0.55, "c": 0.60}, wrong={"a"})
    assert [_handle_at_minus_x(points, r) for r in agree_on_ends(points, signature(points), ranked, held)] == [True] * 3
    # a clear best (the others at 1.5x its distance or more: probably the object's own class) keeps its reading
    points, ranked, held = _hammer_entries({"a": 0.10, "b": 0.50, "c": 0.55}, wrong={"b", "c"})
    assert [_handle_at_minus_x(points, r) for r in agree_on_ends(points, signature(points), ranked, held)] == [True] * 3
    # an entry without held parts neither votes nor is turned
    points, ranked, held = _hammer_entries({"a": 0.50, "b": 0.55}, wrong={"b"})
    agreed = agree_on_ends(points, signature(points), ranked, {"a": [0]})
    assert [_handle_at_minus_x(points, r) for r in agreed] == [True, False] and not agreed[1].agreed


@pytest.mark.parametrize("cls", ["mug", "hammer", "pan", "bottle"])
def test_the_nearest_view_of_the_own_class_puts_the_held_part_where_the_new_shape_has_it(index: ShapeIndex, cls: str):
    from services.transfer.evaluation import render_partial
    from services.transfer.retrieval import part_centres
    from services.transfer.training import LabelledShape

    m = generate(cls, 8300)  # neither a library seed (1-4) nor one of eval toh's (7100+)
    shape = LabelledShape("q", cls, m.vertices, m.faces, m.part_labels, list(m.part_names))
    ex = get_exemplar(f"{cls}-{'cook' if cls == 'pan' else 'hammer' if cls == 'hammer' else 'drink'}")
    rng = np.random.default_rng(5)
    told = 0
    for _ in range(3):
        points, nearest, _ = render_partial(shape, rng)
        held = np.isin(m.part_labels[nearest], [list(m.part_names).index(p) for p in ex.human_parts])
        entry = next(r for r in index.rank(points) if r.exemplar_id == ex.id)
        centres = part_centres(points, signature(points), entry, list(ex.part_names))
        if not centres:  # the view could not tell the ends apart: no anchors, not wrong ones
            continue
        told += 1
        other = next(p for p in ex.part_names if p not in ex.human_parts)
        to_held, to_other = (np.linalg.norm(points - centres[p], axis=1)[held].mean()
                             for p in (ex.human_parts[0], other))
        assert to_held < to_other
    assert told >= 2
