"""The human area on real RGB-D data: how well what the planner keeps the hand off covers the part
a person holds, on real sensor frames (item 6 of issue 15).

Two sets, both from ``../shared/data`` (nothing is copied):

- the RealSense mug frame ``real_frames/graspgpt_mug_1.npz`` (the depth segmenter, as a user runs
  it), against the hand-drawn handle mask shipped as the test fixture
  ``tests/perception/fixtures/graspgpt_mug_1_handle.json``; the chosen grasp is checked too: its
  closing region must hold no cloud point of the handle;
- the UMD_i crops of the classes the knowledge table knows whose primary grasp region is labelled
  (``label_rank[..., 0] == 1``), with the crop's own mask (the ``mask`` segmenter), each class's
  first listed (conventional) task. UMD ships no intrinsics and no crop offsets: the crop is
  back-projected with a nominal Kinect focal length (:data:`UMD_FOCAL_PX`) about its centre, the
  camera pose unknown (identity), so the table comes from the plane fitted beside the object.

The figure is an IoU on the image: each pixel of the object's mask takes the human-area flag of
its nearest cloud point in the image (the cloud is downsampled), and is compared with the part's
mask. A part the segmentation lost counts as missed.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: The RealSense frame and its hand-drawn handle mask.
REALSENSE_FRAME = "real_frames/graspgpt_mug_1.npz"
HANDLE_FIXTURE = (Path(__file__).resolve().parents[2] / "tests" / "perception" / "fixtures"
                  / "graspgpt_mug_1_handle.json")
#: Nominal focal length (pixels) of the UMD sensor (a Kinect-class 640x480 camera); UMD ships none.
UMD_FOCAL_PX = 525.0
#: UMD classes evaluated by default: known to the knowledge table, with a labelled grasp region.
UMD_CLASSES: tuple[str, ...] = ("mug", "knife", "spoon", "hammer", "scissors", "ladle")


def polygon_mask(shape: tuple[int, int], outer: list[list[float]], holes: list[list[list[float]]] = ()
                 ) -> np.ndarray:  # type: ignore[assignment]
    """(H, W) bool: the pixels whose centres lie inside the ``outer`` polygon (image x, y) and
    outside every one of ``holes``."""
    from matplotlib.path import Path as Polygon

    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w]
    centres = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
    inside = Polygon(np.asarray(outer, dtype=np.float64)).contains_points(centres)
    for hole in holes:
        inside &= ~Polygon(np.asarray(hole, dtype=np.float64)).contains_points(centres)
    return inside.reshape(h, w)


def load_handle_mask(shape: tuple[int, int], path: Path = HANDLE_FIXTURE) -> np.ndarray:
    """The hand-drawn handle mask (H, W) of the RealSense mug frame."""
    spec = json.loads(Path(path).read_text())
    return polygon_mask(shape, spec["outer"], spec.get("holes", []))


def area_on_mask(object_mask: np.ndarray, pixel_index: np.ndarray, area: np.ndarray) -> np.ndarray:
    """(H, W) bool: the object's mask pixels whose nearest cloud point in the image (``pixel_index``
    (N,) flat, ``area`` (N,) bool) is in the area."""
    from scipy.spatial import cKDTree

    h, w = object_mask.shape
    ys, xs = np.divmod(np.asarray(pixel_index, dtype=np.int64), w)
    rows, cols = np.nonzero(object_mask)
    out = np.zeros((h, w), dtype=bool)
    if len(rows) and len(ys):
        _, nearest = cKDTree(np.stack([ys, xs], axis=1)).query(np.stack([rows, cols], axis=1))
        out[rows, cols] = np.asarray(area, dtype=bool)[nearest]
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = float(np.sum(a | b))
    return float(np.sum(a & b)) / union if union else 0.0


@dataclass
class Case:
    """One real frame to plan on, with the pixels of the part the person holds."""

    name: str
    object_class: str
    task: str
    frame: Any
    truth: np.ndarray
    segmenter: str


def umd_frame(sample: Any, focal_px: float = UMD_FOCAL_PX) -> Any:
    """The wire frame of a UMD crop (nominal intrinsics about the crop centre, identity pose)."""
    from shared.wire.common import Frame

    h, w = sample.depth.shape
    K = np.array([[focal_px, 0.0, (w - 1) / 2], [0.0, focal_px, (h - 1) / 2], [0.0, 0.0, 1.0]])
    return Frame(rgb=sample.rgb, depth=sample.depth, K=K, T_world_camera=np.eye(4), mask=sample.mask,
                 camera="umd")


def conventional_task(object_class: str) -> str:
    """The first use the knowledge table lists for the class (how it is conventionally held)."""
    from database.knowledge import load_knowledge

    return load_knowledge()[0].objects[object_class].uses[0].task


def realsense_case(data_dir: Path) -> Case:
    from shared.scene import load_scene, scene_to_frame

    scene = load_scene(data_dir / REALSENSE_FRAME)
    return Case("realsense/graspgpt_mug_1", "mug", "drink", scene_to_frame(scene),
                load_handle_mask(scene.depth.shape), "depth")


def umd_cases(data_dir: Path, classes: tuple[str, ...] = UMD_CLASSES) -> Iterator[Case | str]:
    """The UMD crops of ``classes`` with a labelled grasp region; a crop the archive holds
    incompletely comes back as a note (its name and why)."""
    from database.real import DataError, load_umd, umd_samples

    for object_class in classes:
        task = conventional_task(object_class)
        for stem in umd_samples(data_dir, object_class):
            try:
                sample = load_umd(stem, data_dir)
            except DataError as exc:
                yield f"{stem}: {exc}"
                continue
            if sample.grasp.any():
                yield Case(f"umd/{stem}", object_class, task, umd_frame(sample), sample.grasp, "mask")


async def run_case(buses: dict[str, Any], case: Case) -> dict[str, Any]:
    """The pipeline on one case: the IoU of the planner's human area with the part, and whether the
    chosen grasp's closing region holds a cloud point of the part."""
    from cli.evaluation.toh import CaseBus, closing_region_counts
    from shared.bus import BusError
    from shared.channels import rpc
    from shared.pipeline import Pipeline, PipelineError
    from shared.wire.perception import SegmentRequest

    defaults = Pipeline(buses["offline"])
    row: dict[str, Any] = {"case": case.name, "class": case.object_class, "task": case.task}
    try:
        segment = await buses["offline"].call(rpc("perception", "segment"), SegmentRequest(
            frame=case.frame, object_name=case.object_class, task_text=case.task, n_regions=defaults.n_regions,
            max_points=defaults.max_points, segmenter=case.segmenter, with_crops=False))
    except BusError as exc:
        return {**row, "iou": 0.0, "error": f"perception: {exc.code}"}
    pixels = np.asarray(segment.pixel_index)
    on_part = case.truth.reshape(-1)[pixels]
    row["part_in_mask"] = round(float((case.truth & segment.mask).sum() / max(case.truth.sum(), 1)), 3)
    bus = CaseBus(buses["offline"], segment)
    try:
        await Pipeline(bus).plan(case.frame, case.object_class, case.task)
    except PipelineError as exc:
        row["error"] = f"{exc.stage}: {exc.code}"
    planned = bus.requests.get("plan_grasp")
    if planned is None:
        return {**row, "iou": 0.0}
    area = np.asarray(planned.human_area, dtype=bool)
    row["iou"] = round(iou(area_on_mask(segment.mask, pixels, area), case.truth), 3)
    transfer = bus.replies.get("transfer")
    if transfer is not None:
        row["iou_transfer"] = round(iou(area_on_mask(segment.mask, pixels, np.asarray(transfer.human_area)),
                                        case.truth), 3)
        row["alignment"] = transfer.alignment.method
    localise = bus.replies.get("localise")
    if localise is not None:
        row["labels"] = [label.part for label in sorted(localise.labels, key=lambda lab: lab.region_index)]
    grasp = bus.replies.get("plan_grasp")
    if grasp is not None and len(grasp.width_m):
        _, n_part = closing_region_counts(np.asarray(grasp.T_world_grasp[0]), float(grasp.width_m[0]),
                                          np.asarray(segment.points_world), on_part)
        row["grasp_on_part_points"] = n_part
    return row


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean IoU per class (and how many grasps touched the part)."""
    classes: dict[str, dict[str, Any]] = {}
    for object_class in dict.fromkeys(r["class"] for r in rows):
        mine = [r for r in rows if r["class"] == object_class]
        ious = [r["iou"] for r in mine]
        classes[object_class] = {"n": len(mine), "iou_mean": round(float(np.mean(ious)), 3),
                                 "iou_median": round(float(np.median(ious)), 3),
                                 "grasps_on_part": sum(r.get("grasp_on_part_points", 0) > 0 for r in mine),
                                 "errors": sum("error" in r for r in mine)}
    return classes


async def evaluate(data_dir: Path, *, realsense: bool = True, classes: tuple[str, ...] = UMD_CLASSES,
                   progress: Any = None) -> dict[str, Any]:
    """``{"realsense": row | None, "umd": {"rows", "classes", "skipped"}}``."""
    from cli.evaluation.toh import in_process_stack

    out: dict[str, Any] = {"realsense": None, "umd": {"rows": [], "classes": {}, "skipped": []}}
    async with in_process_stack(False) as (buses, notes):
        out["transfer"] = notes["transfer"]
        if realsense:
            out["realsense"] = await run_case(buses, realsense_case(data_dir))
            if progress is not None:
                progress(out["realsense"])
        for case in umd_cases(data_dir, classes):
            if isinstance(case, str):
                out["umd"]["skipped"].append(case)
                continue
            row = await run_case(buses, case)
            out["umd"]["rows"].append(row)
            if progress is not None:
                progress(row)
    out["umd"]["classes"] = summarise(out["umd"]["rows"])
    return out
