"""The default segmenter: support-plane removal, voxel clustering, choice of the queried cluster."""

from __future__ import annotations

import contextlib

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError, cKDTree

from services.perception.candidates import choose, summarise
from services.perception.clusters import label_clusters
from services.perception.errors import PerceptionError
from services.perception.frames import FrameView
from services.perception.plane import SupportPlane, fit_support_plane, robust_sigma, smooth_over_pixels
from services.perception.segmenters.base import SEGMENTERS, Query, Segmentation
from services.perception.settings import PerceptionSettings
from shared.errors import ErrorCode

#: Depth noise multiples above the table below which a point counts as table.
NOISE_SIGMAS = 4.0
#: Colour samples of the object and of the table; the nearest ``COLOUR_VOTES`` vote on a pixel
#: (a few stray table pixels among the object's samples do not decide).
COLOUR_SAMPLES = 96
COLOUR_VOTES = 7
#: Pixel rings the object's base may grow by into the band near the table.
MAX_GROW_PX = 12
#: Pixel rings it may grow by into pixels without depth (dropped depth edges).
MAX_EDGE_PX = 3


def up_in_camera(T_world_camera: np.ndarray) -> np.ndarray | None:
    """World +z in the camera frame, or ``None`` where the pose is the identity (unknown)."""
    if np.allclose(T_world_camera, np.eye(4)):
        return None
    return T_world_camera[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def table_plane(view: FrameView, distance_m: float, rows: np.ndarray | None = None) -> SupportPlane | None:
    """The support plane of the view's cloud (or of its ``rows``), preferring horizontal planes."""
    points = view.points_camera if rows is None else view.points_camera[rows]
    return fit_support_plane(points, up_camera=up_in_camera(view.T_world_camera), distance_m=distance_m)


def colour_features(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> (..., 3) float32 features that shadows change little: chromaticity
    (r, g over r + g + b) and a down-weighted brightness."""
    c = rgb.astype(np.float32) / np.float32(255)
    total = c.sum(axis=-1, keepdims=True) + np.float32(1e-3)
    return np.concatenate([c[..., :2] / total, 0.25 * total / 3], axis=-1)


def votes_among_nearest(distance2: np.ndarray, k: int, n_first: int) -> np.ndarray:
    """(N,) how many of the ``k`` smallest entries of each row of ``distance2`` (N, S), S > k, lie in
    its first ``n_first`` columns, as ``(np.argpartition(distance2, k, axis=1)[:, :k] < n_first).sum(axis=1)``
    counts them. Where the k-th and (k+1)-th smallest differ, the k smallest are those at most the
    k-th (:func:`numpy.partition`, a sixth of argpartition's time on these rows); the rows with a
    tie there take argpartition's own choice."""
    part = np.partition(distance2, [k - 1, k], axis=1)
    kth = part[:, k - 1]
    votes = (distance2[:, :n_first] <= kth[:, None]).sum(axis=1)
    tied = np.flatnonzero(kth == part[:, k])
    if len(tied):
        votes[tied] = (np.argpartition(distance2[tied], k, axis=1)[:, :k] < n_first).sum(axis=1)
    return votes


def grow_base_by_colour(view: FrameView, rows: np.ndarray, band: np.ndarray, reach_m: float, *,
                        seed: int = 0) -> np.ndarray:
    """The object's mask (H, W) bool: its ``rows`` plus the pixels of its silhouette that depth
    alone cannot give it.

    Three kinds of pixel touching the object in the image join it when most of their colour's
    nearest neighbours among samples of the object and of the table around it are object samples
    (in :func:`colour_features`, so a shadow on the table stays table): the object's base, valid
    pixels of ``band`` (N,) bool (less than the noise band above the table) at most
    :data:`MAX_GROW_PX` from it and within ``reach_m`` of an object point in 3-D; pixels without
    depth at most :data:`MAX_EDGE_PX` from it (sensors drop depth edges); and the pixels it
    encloses (a mug's inside bottom, not the table seen through its handle). Where the object has
    the table's colour little is added.
    """
    h, w = view.shape
    mask = np.zeros(view.shape, dtype=bool)
    mask.reshape(-1)[view.pixel_index[rows]] = True
    ys, xs = np.divmod(view.pixel_index[rows], w)
    pad = 2 * MAX_GROW_PX
    box = np.s_[max(0, ys.min() - pad):min(h, ys.max() + pad + 1), max(0, xs.min() - pad):min(w, xs.max() + pad + 1)]
    row_image = np.full(h * w, -1, dtype=np.int64)
    row_image[view.pixel_index] = np.arange(len(view.pixel_index))
    window_rows = row_image.reshape(h, w)[box]
    valid = window_rows >= 0
    window_band = np.zeros(window_rows.shape, dtype=bool)
    window_band[valid] = band[window_rows[valid]]
    window_mask = mask[box]
    rings = ndimage.distance_transform_cdt(~window_mask, metric="chessboard")  # pixels to the object
    table_far = window_band & (rings > MAX_GROW_PX + MAX_GROW_PX // 2)
    base = window_band & (rings <= MAX_GROW_PX)
    base_rows = window_rows[base]
    anchor = view.points_camera[rows[:: max(1, len(rows) // 4000)]]
    distance, _ = cKDTree(anchor).query(view.points_camera[base_rows], distance_upper_bound=reach_m)
    base[base] = np.isfinite(distance)
    enclosed = ndimage.binary_fill_holes(window_mask) & ~window_mask
    reachable = base | (~valid & (rings <= MAX_EDGE_PX)) | enclosed
    if not reachable.any() or not table_far.any():
        return mask
    features = colour_features(view.rgb[box])
    rng = np.random.default_rng(seed)
    object_samples = features[window_mask][rng.choice(len(rows), min(COLOUR_SAMPLES, len(rows)), replace=False)]
    table_features = features[table_far]
    table_samples = table_features[rng.choice(len(table_features), min(COLOUR_SAMPLES, len(table_features)),
                                              replace=False)]
    samples = np.concatenate([object_samples, table_samples])
    # one vote per distinct colour: pixels of the same RGB have the same features, hence the same vote
    rgb = view.rgb[box][reachable].astype(np.int32)
    _, first, colour_of = np.unique((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2], return_index=True,
                                    return_inverse=True)
    test = features[reachable][first]
    distance2 = (samples**2).sum(axis=1) - 2.0 * test @ samples.T  # + |test|^2: the same order
    objectish = np.zeros(window_rows.shape, dtype=bool)
    votes = votes_among_nearest(distance2, COLOUR_VOTES, len(object_samples))
    objectish[reachable] = (2 * votes > COLOUR_VOTES)[colour_of.reshape(-1)]
    pieces, _ = ndimage.label(window_mask | objectish, structure=np.ones((3, 3), dtype=bool))
    mask[box] = np.isin(pieces, np.unique(pieces[window_mask]))  # the pieces touching the object
    return mask


def merge_stacked(points: np.ndarray, heights: np.ndarray, labels: np.ndarray, normal: np.ndarray,
                  margin_m: float = 0.005) -> np.ndarray:
    """Join each cluster standing on top of a larger one to it.

    Seen from above, a bottle's cap and its shoulders are apart in 3-D (the cap's side is hidden),
    yet two objects cannot share a footprint on the table: a cluster whose footprint centre lies
    inside a larger cluster's footprint (its convex hull, grown by ``margin_m``) and whose median
    height is above that one's belongs to it. ``points`` (N, 3), ``heights`` (N,) above the plane
    of unit ``normal`` (3,), ``labels`` (N,) from :func:`label_clusters` (0 the largest, -1 noise).
    Returns the new labels (a merged cluster takes the larger one's label).
    """
    n = int(labels.max()) + 1 if len(labels) else 0
    if n < 2:
        return labels
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    footprint = np.c_[points @ u, points @ np.cross(normal, u)]
    hulls: dict[int, ConvexHull] = {}
    for label in range(n - 1):
        member = footprint[labels == label]
        with contextlib.suppress(QhullError, ValueError):  # flat or tiny: no hull, no merge
            hulls[label] = ConvexHull(member[:: max(1, len(member) // 2000)])
    merged = labels.copy()
    for small in range(n - 1, 0, -1):  # smallest first, so merges chain up to the largest
        member = labels == small
        centre = np.append(footprint[member].mean(axis=0), 1.0)
        height = np.median(heights[member])
        for big in range(small):
            hull = hulls.get(big)
            if hull is not None and np.all(hull.equations @ centre <= margin_m) \
                    and height > np.median(heights[labels == big]):
                merged[merged == small] = big
                break
    return merged


class DepthSegmenter:
    """Table plane by RANSAC, points above it clustered on a voxel grid, the query's cluster chosen."""

    name = "depth"

    def __init__(self, settings: PerceptionSettings) -> None:
        self.settings = settings

    def segment(self, view: FrameView, query: Query) -> Segmentation:
        s = self.settings
        plane = table_plane(view, s.plane_distance_m)
        if plane is None:
            raise PerceptionError(ErrorCode.NO_SUPPORT_PLANE,
                                  "no horizontal support plane found in the depth")
        heights = plane.heights(view.points_camera)
        # a point stands on the table when its 3x3-smoothed height clears the smoothed noise (a
        # flat handle 4 mm up is told from sensor noise) and its own height clears 1.5 sigma
        # (a table pixel beside an object's edge, raised only by the smoothing, is not)
        smoothed = smooth_over_pixels(heights, view.pixel_index, view.shape)
        band_m = max(s.min_height_m, NOISE_SIGMAS * robust_sigma(smoothed[plane.inliers][::7]))
        is_above = (smoothed > band_m) & (heights > 1.5 * plane.noise_m) & (heights < s.max_object_size_m)
        above = np.flatnonzero(is_above)
        in_band = ~is_above & (np.abs(heights) <= max(s.min_height_m, NOISE_SIGMAS * plane.noise_m))
        # clusters down to a quarter of a usable cloud are reported (a too small object is told
        # apart from no object); smaller ones are noise
        labels = label_clusters(view.points_camera[above], s.cluster_voxel_m,
                                min_points=max(10, s.min_object_points // 4))
        labels = merge_stacked(view.points_camera[above], heights[above], labels, plane.plane[:3])
        candidates, rejected = [], []
        for label in np.unique(labels[labels >= 0]):
            rows = above[labels == label]
            c = summarise(view, rows, plane, len(candidates))
            # no test of resting on the table: seen from above, a bottle shows only its top
            if max(c.length_m, c.height_m) > s.max_object_size_m:
                rejected.append(f"{max(c.length_m, c.height_m):.2f} m, larger than an object")
            else:
                candidates.append((c, rows))
        if not candidates:
            raise PerceptionError(
                ErrorCode.NO_OBJECT,
                f"no object above the table ({len(above)} points above it; clusters set aside: "
                f"{'; '.join(rejected) or 'none of more than a few points'})",
                points_above_table=len(above), rejected=rejected, table_noise_m=plane.noise_m)
        choice = choose([c for c, _ in candidates], query.object_name, query.task_text)
        for i, (c, _) in enumerate(candidates):
            c.score = choice.scores[i]
            c.chosen = i == choice.chosen
        mask = grow_base_by_colour(view, candidates[choice.chosen][1], in_band, 1.5 * s.cluster_voxel_m)
        reason = choice.reason + (f" ({len(rejected)} other clusters set aside)" if rejected else "")
        return Segmentation(mask=mask, plane_camera=plane.plane, candidates=[c for c, _ in candidates],
                            chosen=choice.chosen, reason=reason, ambiguous=choice.ambiguous)


@SEGMENTERS.register("depth")
def _make(settings: PerceptionSettings) -> DepthSegmenter:
    return DepthSegmenter(settings)
