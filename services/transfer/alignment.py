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

import numpy as np
from scipy.spatial import cKDTree

from shared.geometry import axis_angle, rotation_between

#: Roll angles tried about the alignment axis.
N_ROLL = 24
#: Translation-only ICP steps per roll candidate.
ICP_STEPS = 4
#: Query points used in the roll search.
SEARCH_POINTS = 512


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
          up: np.ndarray | None = None) -> AlignmentResult:
    """The similarity taking ``query`` (N, 3) into the frame of ``exemplar`` (V, 3).

    ``pairs`` are (query part, exemplar part) matches; the two whose centres are known and farthest
    apart define the axis (``method="part_axis"``); without them the principal axes are matched,
    both signs tried (``method="principal_axis"``), and with ``up`` (3,) in the query's frame the
    upright search too (``method="upright"``) where it fits better. Scale = ratio of the extents
    along the axis (upright: along the widest horizontal direction).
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
    tree = cKDTree(x)
    proj_e = x @ axis_e
    mid_e = 0.5 * (proj_e.min() + proj_e.max())
    perp_e = x.mean(axis=0) - (x.mean(axis=0) @ axis_e) * axis_e

    rng = np.random.default_rng(0)
    sample = q[rng.choice(len(q), SEARCH_POINTS, replace=False)] if len(q) > SEARCH_POINTS else q

    def fit(R: np.ndarray, scale: float) -> tuple[float, np.ndarray]:
        """Chamfer and translation of the rotated, scaled sample after translation-only ICP."""
        y = scale * sample @ R.T
        py = y @ axis_e
        centre = y.mean(axis=0)
        t = (mid_e - 0.5 * (py.min() + py.max())) * axis_e + perp_e - (centre - (centre @ axis_e) * axis_e)
        for _ in range(ICP_STEPS):
            _, idx = tree.query(y + t)
            t = t + np.mean(x[idx] - (y + t), axis=0)
        d, _ = tree.query(y + t)
        return float(d.mean()), t

    poses = []
    for sign in signs:
        aq = sign * axis_q / np.linalg.norm(axis_q)
        proj_q = q @ aq
        scale = float(proj_e.max() - proj_e.min()) / max(float(proj_q.max() - proj_q.min()), 1e-9)
        poses.append((axis_e, rotation_between(aq, axis_e), scale))
    score, roll, R, scale, t = _search_turns(poses, lambda R, scale, axis: fit(R, scale), n_roll)
    R, t, scale, score = _refine(sample, x, tree, R, t, scale, score)
    result = AlignmentResult(Similarity(R, t, scale), method, float(np.degrees(roll)) % 360.0, score, used)
    if used or up is None:
        return result
    upright = align_upright(sample, x, tree, np.asarray(up, dtype=np.float64), n_roll)
    return upright if upright.chamfer < result.chamfer else result


def align_upright(sample: np.ndarray, x: np.ndarray, tree: cKDTree, up: np.ndarray,
                  n_yaw: int = N_ROLL) -> AlignmentResult:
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

    centre_x = x.mean(axis=0)

    def fit(R: np.ndarray, scale: float, up_e: np.ndarray) -> tuple[float, np.ndarray]:
        """Chamfer and translation of the turned, scaled sample standing on the exemplar's foot."""
        y = scale * sample @ R.T
        t = centre_x - y.mean(axis=0)
        t = t - (t @ up_e) * up_e + float((x @ up_e).min() - (y @ up_e).min()) * up_e
        for _ in range(ICP_STEPS):
            _, idx = tree.query(y + t)
            t = t + np.mean(x[idx] - (y + t), axis=0)
        d, _ = tree.query(y + t)
        return float(d.mean()), t

    score, yaw, R, scale, t = _search_turns(poses, fit, n_yaw)
    R, t, scale, score = _refine(sample, x, tree, R, t, scale, score)
    return AlignmentResult(Similarity(R, t, scale), "upright", float(np.degrees(yaw)) % 360.0, score, [])


def _search_turns(poses: list[tuple[np.ndarray, np.ndarray, float]],
                  fit: Callable[[np.ndarray, float, np.ndarray], tuple[float, np.ndarray]],
                  n: int) -> tuple[float, float, np.ndarray, float, np.ndarray]:
    """Turn each pose ``(axis (3,), R0 (3, 3), scale)`` by ``n`` angles about its axis (rotation
    ``axis_angle(axis, a) @ R0``), score each by ``fit(R, scale, axis) -> (chamfer, t)``, refine the
    two best over half a step either side; the best ``(chamfer, angle, R, scale, t)``."""
    step = 2 * np.pi / n
    coarse = []
    for k, (axis, R0, scale) in enumerate(poses):
        for a in np.arange(n) * step:
            coarse.append((fit(axis_angle(axis, a) @ R0, scale, axis)[0], a, k))
    coarse.sort(key=lambda c: c[0])
    best: tuple[float, float, np.ndarray, float, np.ndarray] | None = None
    for _, a0, k in coarse[:2]:
        axis, R0, scale = poses[k]
        for a in a0 + np.linspace(-step / 2, step / 2, 15):
            R = axis_angle(axis, a) @ R0
            score, t = fit(R, scale, axis)
            if best is None or score < best[0]:
                best = (score, float(a), R, scale, t)
    assert best is not None
    return best


def _refine(q: np.ndarray, x: np.ndarray, tree: cKDTree, R: np.ndarray, t: np.ndarray, scale: float,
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
