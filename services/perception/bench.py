"""Latency of the perception stage on a rendered 640x480 frame (``aft-handover bench`` calls this).

``python -m services.perception.bench [repeats]`` prints the figures as JSON.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from collections import defaultdict
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from shared.scene import Scene


def bench_segment(repeats: int = 5, *, object_class: str = "mug", seed: int = 0, segmenter: str = "depth",
                  scene: Scene | None = None) -> dict[str, Any]:
    """Run :func:`segment_frame` ``repeats`` times (after one warm-up) on a rendered scene of
    ``object_class`` (``database.render``: 640x480, sensor noise; or the given ``scene`` of it)
    and report the median and the spread of the wall time, the median CPU time of this process
    (less sensitive to other load on the machine) and the median of each stage (ms)."""
    from database.render import random_scene
    from services.perception.pipeline import segment_frame
    from services.perception.segmenters import create
    from services.perception.settings import PerceptionSettings
    from shared.scene import scene_to_frame
    from shared.wire.perception import SegmentRequest

    if scene is None:
        scene = random_scene([object_class], seed)
    frame = scene_to_frame(scene).model_copy(update={"mask": None})
    settings = PerceptionSettings()
    stage = create(segmenter, settings)
    request = SegmentRequest(object_name=object_class)
    segment_frame(frame, request, stage, settings)  # warm-up: imports, allocator
    wall_ms: list[float] = []
    cpu_ms: list[float] = []
    stages: dict[str, list[float]] = defaultdict(list)
    for _ in range(max(1, repeats)):
        t0, c0 = time.perf_counter(), time.process_time()
        reply = segment_frame(frame, request, stage, settings)
        wall_ms.append((time.perf_counter() - t0) * 1e3)
        cpu_ms.append((time.process_time() - c0) * 1e3)
        for name, ms in reply.timings_ms.items():
            stages[name].append(ms)
    h, w = frame.depth.shape
    return {
        "stage": "perception.segment", "segmenter": segmenter, "object": object_class, "frame": f"{w}x{h}",
        "repeats": len(wall_ms), "median_ms": round(statistics.median(wall_ms), 2),
        "min_ms": round(min(wall_ms), 2), "max_ms": round(max(wall_ms), 2),
        "cpu_median_ms": round(statistics.median(cpu_ms), 2),
        "stages_median_ms": {name: round(statistics.median(v), 2) for name, v in stages.items()},
        "points": len(reply.points_world), "points_before_downsampling": reply.n_points_before_downsampling,
        "regions": len(reply.regions),
    }


if __name__ == "__main__":
    print(json.dumps(bench_segment(int(sys.argv[1]) if len(sys.argv) > 1 else 5), indent=2))
