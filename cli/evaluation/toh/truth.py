"""Ground truth and the success test (pure): dense labelled samples of the whole placed mesh, and
whether a grasp's closing region holds the object and none of the person's part.

The closing region is the grasp planner hand's own
(:meth:`shared.robot.ParallelJawHand.closing_region`: the volume between the finger
pads at the commanded opening), so the test and the planner agree on what the hand holds; the
samples cover the unseen side of the object too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cli.evaluation.toh.pairs import Trial
from shared.robot import FRANKA_HAND, ParallelJawHand

#: Surface samples per square metre of the ground-truth mesh (one per 2 mm^2).
SAMPLES_PER_M2 = 5e5
#: Object samples the closing region must hold for the grasp to hold the object.
MIN_HELD_POINTS = 10


def surface_samples(vertices: np.ndarray, faces: np.ndarray, part_labels: np.ndarray, n: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform points (n, 3) on the triangle mesh and their part labels (n,): the label of
    the nearest corner of the triangle hit (as the renderer labels pixels)."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(faces), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    bary = np.stack([1 - u - v, u, v], axis=1)
    points = np.einsum("nk,nkd->nd", bary, tri[f])
    labels = part_labels[faces[f, np.argmax(bary, axis=1)]]
    return points, labels


def mesh_area_m2(vertices: np.ndarray, faces: np.ndarray) -> float:
    tri = vertices[faces]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())



def closing_region_counts(T_world_grasp: np.ndarray, width_m: float, points: np.ndarray, human: np.ndarray,
                          hand: ParallelJawHand = FRANKA_HAND) -> tuple[int, int]:
    """Object points (N, 3) world and their person's-part mask (N,) -> (points, person's-part points)
    inside the grasp's closing region (the hand's :meth:`~ParallelJawHand.closing_region`)."""
    inside = hand.closing_region(points, np.asarray(T_world_grasp, dtype=float), width_m)
    return int(inside.sum()), int((inside & np.asarray(human, dtype=bool)).sum())


def is_success(n_object: int, n_human: int, min_object: int = MIN_HELD_POINTS) -> bool:
    """The grasp holds the object and leaves the person's part free."""
    return n_object >= min_object and n_human == 0


def area_scores(predicted: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Precision and recall of a predicted human area (N,) against the person's part (N,)."""
    p, t = np.asarray(predicted, bool), np.asarray(truth, bool)
    tp = float(np.sum(p & t))
    return {"precision": round(tp / float(p.sum()), 3) if p.any() else 0.0,
            "recall": round(tp / float(t.sum()), 3) if t.any() else 0.0}


@dataclass
class RenderedTrial:
    """The scene of a trial with its ground truth: surface samples (S, 3) world, their person's-part
    mask (S,)."""

    trial: Trial
    scene: Any
    frame: Any
    gt_points: np.ndarray
    gt_human: np.ndarray
    part_id: int

    def cloud_human(self, pixel_index: np.ndarray) -> np.ndarray:
        """(N,) bool: which of the perceived points (by ``row * W + col``) lie on the person's part."""
        pix = np.asarray(pixel_index)
        return (self.scene.instance_ids.ravel()[pix] == 1) & (self.scene.part_ids.ravel()[pix] == self.part_id)


def render_trial(trial: Trial) -> RenderedTrial:
    """The object on the table in a random resting yaw, seen from a random robot-camera pose."""
    from database.render import place_on_table, render, sample_camera_pose
    from shared.scene import scene_to_frame

    rng = np.random.default_rng(trial.seed)
    placed = place_on_table([trial.mesh], rng)
    target = placed[0].T_world_object[:3, 3].copy()
    target[2] = 0.02
    scene = render(placed, sample_camera_pose(rng, target), seed=int(rng.integers(2**31)))
    m, T = trial.mesh, placed[0].T_world_object
    world = m.vertices @ T[:3, :3].T + T[:3, 3]
    n = int(np.clip(mesh_area_m2(m.vertices, m.faces) * SAMPLES_PER_M2, 5_000, 200_000))
    points, labels = surface_samples(world, m.faces, m.part_labels, n, rng)
    part_id = list(m.part_names).index(trial.pair.human_part)
    return RenderedTrial(trial, scene, scene_to_frame(scene), points, labels == part_id, part_id)

