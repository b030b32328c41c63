"""Canonical alignment of a query cloud on an exemplar (paper Sec. 3.2.3 ii).

Centre, scale and rotate the query so that the axis through its matched part centres lines up with
the axis through the exemplar's corresponding part centres; the remaining roll about that axis (and
the axis sign, when it comes from PCA) is chosen by the smallest one-sided chamfer distance of the
query to the exemplar surface, with a few translation-only ICP steps per candidate.

Without two matched part centres the axis falls back to PCA, which a partial view often tilts (the
visible half of a mug's body). When the world's ``up`` (the table normal) is known, the object also
is tried upright: each exemplar principal direction, either sign, turned onto ``up``, the yaw about
it searched, the query's foot on the exemplar's; the better fit of the two searches wins.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from services.transfer.nearest import ExactNearest, NearestGrid
from shared.geometry import axis_angle, rotation_between

#: Roll angles tried about the alignment axis.
N_ROLL = 24
#: Translation-only ICP steps per roll candidate.
ICP_STEPS = 4
#: Query points used in the roll search.
SEARCH_POINTS = 512
#: Turns tried from half a coarse step before to half a step after each of the best coarse turns.
#: Fewer are cheaper but tip near-ties: 5, 9 or 11 keep every test cloud's rotation within 1 degree
#: (``_refine`` turns the rest) yet one mug view then ends ``principal_axis`` instead of ``upright``
#: (equal chamfer); 3 misses a rotation by 3 degrees.
FINE_TURNS = 15
#: Translation-ICP steps after which clearly worse roll candidates stop (see ``_fit_translations``).
PRUNE_AFTER = 2
#: A candidate stops when its chamfer exceeds this multiple of the best one's ...
PRUNE_RATIO = 1.5
#: ... unless it is among this many best.
KEEP_AT_LEAST = 6
#: Only the best coarse turn is refined when its chamfer is below this fraction of the runner-up's.
CLEAR_RATIO = 0.7
#: Where a candidate first sits along its axis (see ``_start_translations``): the middles of the
#: extents on each other (the axis search), or the lowest points (the upright search: on the table).
MID_EXTENT = 0.5
FOOT = 0.0


class Nearest(Protocol):
    """A nearest-neighbour index of the exemplar's points: exact (:class:`ExactNearest`,
    :class:`scipy.spatial.cKDTree`) or within a cell (:class:`NearestGrid`)."""

    def query(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(distance (N,), index (N,))`` for ``x`` (N, 3)."""
        ...


@dataclass(frozen=True)
class Similarity:
    """``x_exemplar = scale * rotation @ x_query + translation``."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N, 3)."""
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def matrix(self) -> np.ndarray:
        """The (4, 4) homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3] = self.scale * self.rotation
        T[:3, 3] = self.translation
        return T


@dataclass(frozen=True)
class AlignmentResult:
    transform: Similarity
    method: str
    roll_deg: float
    chamfer: float
    axis_pairs: list[tuple[str, str]]


def principal_axis(points: np.ndarray) -> np.ndarray:
    """Unit direction (3,) of largest variance."""
    centred = points - points.mean(axis=0)
    return np.linalg.svd(centred, full_matrices=False)[2][0]


def part_centres(vertices: np.ndarray, part_labels: np.ndarray, part_names: list[str]) -> dict[str, np.ndarray]:
    """Mean position (3,) of each labelled part present in ``part_labels`` (V,)."""
    return {name: vertices[part_labels == i].mean(axis=0)
            for i, name in enumerate(part_names) if (part_labels == i).any()}


def _axis_pairs(pairs: list[tuple[str, str]], query_centres: dict[str, np.ndarray],
                exemplar_centres: dict[str, np.ndarray]) -> list[tuple[str, str]]:
    """The two usable pairs whose query centres lie farthest apart (or [] if none)."""
    usable = [(q, e) for q, e in pairs if q in query_centres and e in exemplar_centres]
    best: list[tuple[str, str]] = []
    best_d = 1e-6
    for i in range(len(usable)):
        for j in range(i + 1, len(usable)):
            dq = np.linalg.norm(query_centres[usable[i][0]] - query_centres[usable[j][0]])
            de = np.linalg.norm(exemplar_centres[usable[i][1]] - exemplar_centres[usable[j][1]])
            if min(dq, de) > best_d:
                best, best_d = [usable[i], usable[j]], min(dq, de)
    return best


def align(query: np.ndarray, exemplar: np.ndarray, *, pairs: list[tuple[str, str]] = (),  # type: ignore[assignment]
          query_centres: dict[str, np.ndarray] | None = None,
          exemplar_centres: dict[str, np.ndarray] | None = None, n_roll: int = N_ROLL,
          up: np.ndarray | None = None,
          choose: Callable[[list[AlignmentResult]], AlignmentResult] | None = None,
          grid: NearestGrid | None = None) -> AlignmentResult:
    """The similarity taking ``query`` (N, 3) into the frame of ``exemplar`` (V, 3).

    ``pairs`` are (query part, exemplar part) matches; the two whose centres are known and farthest
    apart define the axis (``method="part_axis"``); without them the principal axes are matched,
    both signs tried (``method="principal_axis"``), and with ``up`` (3,) in the query's frame the
    upright search too (``method="upright"``) where it fits better, or where ``choose`` (given the
    candidates found without part centres) says so (:func:`services.transfer.pose_choice.choose`). Scale =
    ratio of the extents along the axis (upright: along the widest horizontal direction). ``grid``, a
    :class:`NearestGrid` of ``exemplar``, answers the coarse turns' nearest neighbours (cheaper than the
    KD-tree; the same rotations on the test clouds and the demo transfers).
    """
    q = np.asarray(query, dtype=np.float64)
    x = np.asarray(exemplar, dtype=np.float64)
    query_centres = query_centres or {}
    exemplar_centres = exemplar_centres or {}
    used = _axis_pairs(list(pairs), query_centres, exemplar_centres)
    if used:
        (qa, ea), (qb, eb) = used
        axis_q = query_centres[qb] - query_centres[qa]
        axis_e = exemplar_centres[eb] - exemplar_centres[ea]
        signs = [1.0]
        method = "part_axis"
    else:
        axis_q, axis_e = principal_axis(q), principal_axis(x)
        signs = [1.0, -1.0]
        method = "principal_axis"
    axis_e = axis_e / np.linalg.norm(axis_e)
    tree = ExactNearest(x)
    proj_e = x @ axis_e

    rng = np.random.default_rng(0)
    sample = q[rng.choice(len(q), SEARCH_POINTS, replace=False)] if len(q) > SEARCH_POINTS else q

    poses = []
    for sign in signs:
        aq = sign * axis_q / np.linalg.norm(axis_q)
        proj_q = q @ aq
        scale = float(proj_e.max() - proj_e.min()) / max(float(proj_q.max() - proj_q.min()), 1e-9)
        poses.append((axis_e, rotation_between(aq, axis_e), scale))
    score, roll, R, scale, t = _search_turns(poses, sample, x, tree, n_roll, MID_EXTENT, grid)
    R, t, scale, score = _refine(sample, x, tree, R, t, scale, score)
    result = AlignmentResult(Similarity(R, t, scale), method, float(np.degrees(roll)) % 360.0, score, used)
    if used or (up is None and choose is None):
        return result
    candidates = [result]
    if up is not None:
        candidates.append(align_upright(sample, x, tree, np.asarray(up, float), n_roll, grid))
    if choose is not None:
        return choose(candidates)
    return min(candidates, key=lambda c: c.chamfer)


def align_upright(sample: np.ndarray, x: np.ndarray, tree: Nearest, up: np.ndarray,
                  n_yaw: int = N_ROLL, grid: NearestGrid | None = None) -> AlignmentResult:
    """The best similarity that stands the query ``sample`` (S, 3), whose world ``up`` is (3,), on
    the exemplar ``x`` (V, 3) with one of the exemplar's principal directions (either sign) as up.

    Per hypothesis: scale = the exemplar's extent along its widest direction across that up over the
    query's along its widest horizontal direction; the query's lowest point rests at the exemplar's
    lowest along up; each yaw gets translation-only ICP; the best is refined by trimmed ICP.
    """
    up = up / np.linalg.norm(up)
    horizontal = sample - np.outer(sample @ up, up)
    extent_q = float(np.ptp(horizontal @ principal_axis(horizontal)))
    poses = []
    for axis in np.linalg.svd(x - x.mean(axis=0), full_matrices=False)[2]:
        for up_e in (axis, -axis):
            across = x - np.outer(x @ up_e, up_e)
            scale = float(np.ptp(across @ principal_axis(across))) / max(extent_q, 1e-9)
            poses.append((up_e, rotation_between(up, up_e), scale))

    score, yaw, R, scale, t = _search_turns(poses, sample, x, tree, n_yaw, FOOT, grid)
    R, t, scale, score = _refine(sample, x, tree, R, t, scale, score)
    return AlignmentResult(Similarity(R, t, scale), "upright", float(np.degrees(yaw)) % 360.0, score, [])


def _start_translations(y: np.ndarray, axes: np.ndarray, x: np.ndarray, anchor: float) -> np.ndarray:
    """(C, 3) first translations of the turned, scaled samples ``y`` (C, S, 3): along each candidate's
    axis (``axes`` (C, 3), unit) the point at fraction ``anchor`` of the sample's extent goes to the
    same fraction of the exemplar's (``x`` (V, 3)) extent (:data:`MID_EXTENT`: the middles,
    :data:`FOOT`: the lowest points); across the axis the sample's centroid goes to the exemplar's."""
    along_y = np.einsum("csk,ck->cs", y, axes)
    along_x = x @ axes.T  # (V, C)
    lo_y, hi_y = along_y.min(axis=1), along_y.max(axis=1)
    lo_x, hi_x = along_x.min(axis=0), along_x.max(axis=0)
    t = x.mean(axis=0) - y.mean(axis=1)
    shift = (lo_x + anchor * (hi_x - lo_x)) - (lo_y + anchor * (hi_y - lo_y))
    return t + (shift - np.einsum("ck,ck->c", t, axes))[:, None] * axes


def _fit_translations(y: np.ndarray, t: np.ndarray, x: np.ndarray, nearest: Nearest, last: Nearest,
                      steps: int = ICP_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """Translation-only ICP of every candidate at once: ``y`` (C, S, 3) turned, scaled samples from
    translations ``t`` (C, 3); one nearest-neighbour query per step for all candidates, of
    ``nearest`` for the steps and of ``last`` for the chamfers after the last one. After
    :data:`PRUNE_AFTER` steps, candidates whose chamfer is more than :data:`PRUNE_RATIO` times the
    best's stop early (at least :data:`KEEP_AT_LEAST` go on). Returns ``(chamfer (C,), t (C, 3))``,
    the chamfer (mean distance to the exemplar) of each at its last translation."""
    n_c, n_s, _ = y.shape
    chamfer = np.full(n_c, np.inf)
    live = np.arange(n_c)
    t = np.array(t, dtype=np.float64)
    for step in range(steps + 1):
        moved = y[live] + t[live, None, :]
        d, idx = (last if step == steps else nearest).query(moved.reshape(-1, 3))
        chamfer[live] = d.reshape(len(live), n_s).mean(axis=1)
        if step == steps:
            break
        t[live] += (x[idx].reshape(len(live), n_s, 3) - moved).mean(axis=1)
        if step + 1 == PRUNE_AFTER and len(live) > KEEP_AT_LEAST:
            c = chamfer[live]
            rank = np.argsort(np.argsort(c))
            live = live[(c <= PRUNE_RATIO * c.min()) | (rank < KEEP_AT_LEAST)]
    return chamfer, t


def _search_turns(poses: list[tuple[np.ndarray, np.ndarray, float]], sample: np.ndarray, x: np.ndarray,
                  tree: Nearest, n: int, anchor: float,
                  grid: NearestGrid | None = None) -> tuple[float, float, np.ndarray, float, np.ndarray]:
    """Turn each pose ``(axis (3,), R0 (3, 3), scale)`` by ``n`` angles about its axis (rotation
    ``axis_angle(axis, a) @ R0``) and score all turns of all poses together: each turned, scaled
    ``sample`` (C, S, 3) starts from :func:`_start_translations` at ``anchor`` along its axis and gets
    its chamfer from translation-only ICP (:func:`_fit_translations`). The two best are refined by
    :data:`FINE_TURNS` turns over half a step either side (only the best when its chamfer is below
    :data:`CLEAR_RATIO` times the runner-up's); returns the best ``(chamfer, angle, R, scale, t)``.
    With ``grid`` (of ``x``) the coarse turns' ICP steps take its nearest neighbours; the chamfers
    that rank the turns and all of the fine turns take the tree's (exact) ones."""
    step = 2 * np.pi / n

    def score(k: np.ndarray, a: np.ndarray, nearest: Nearest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        axes = np.stack([poses[i][0] for i in k])
        R = np.stack([axis_angle(poses[i][0], angle) @ poses[i][1] for i, angle in zip(k, a, strict=True)])
        scales = np.array([poses[i][2] for i in k])
        y = scales[:, None, None] * np.einsum("sj,cij->csi", sample, R)
        chamfer, t = _fit_translations(y, _start_translations(y, axes, x, anchor), x, nearest, tree)
        return chamfer, t, R

    k = np.repeat(np.arange(len(poses)), n)
    a = np.tile(np.arange(n) * step, len(poses))
    coarse = score(k, a, tree if grid is None else grid)[0]
    top = np.argsort(coarse, kind="stable")[:2]
    if len(top) == 2 and coarse[top[0]] < CLEAR_RATIO * coarse[top[1]]:
        top = top[:1]
    offsets = np.linspace(-step / 2, step / 2, FINE_TURNS)
    k_fine, a_fine = np.repeat(k[top], len(offsets)), (a[top][:, None] + offsets).reshape(-1)
    chamfer, t, R = score(k_fine, a_fine, tree)
    best = int(np.argmin(chamfer))
    return float(chamfer[best]), float(a_fine[best]), R[best], poses[k_fine[best]][2], t[best]


def _refine(q: np.ndarray, x: np.ndarray, tree: Nearest, R: np.ndarray, t: np.ndarray, scale: float,
            score: float, steps: int = 80, keep: float = 0.8, max_turn_deg: float = 30.0,
            max_rescale: float = 0.15) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Trimmed similarity ICP (Umeyama) from ``(scale, R, t)`` on the query sample ``q``; kept only
    where it lowers the chamfer, turns less than ``max_turn_deg`` and rescales by less than
    ``max_rescale`` (rough part centres leave a few degrees and per cent)."""
    R1, t1, s1 = R, t, scale
    for _ in range(steps):
        d, idx = tree.query(s1 * q @ R1.T + t1)
        sel = d <= np.quantile(d, keep)
        a, b = q[sel], x[idx[sel]]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        U, S, Vt = np.linalg.svd((b - cb).T @ (a - ca))
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
        R_new = U @ D @ Vt
        s_new = float(np.clip((S * np.diag(D)).sum() / ((a - ca) ** 2).sum(),
                              scale * (1 - max_rescale), scale * (1 + max_rescale)))
        t_new = cb - s_new * R_new @ ca
        done = np.abs(R_new - R1).max() < 1e-5 and np.abs(t_new - t1).max() < 1e-7
        R1, t1, s1 = R_new, t_new, s_new
        if done:
            break
    d, _ = tree.query(s1 * q @ R1.T + t1)
    turn = np.degrees(np.arccos(np.clip((np.trace(R1 @ R.T) - 1) / 2, -1, 1)))
    if float(d.mean()) < score and turn <= max_turn_deg:
        return R1, t1, s1, float(d.mean())
    return R, t, scale, score
