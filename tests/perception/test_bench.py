"""The perception benchmark runs the stage on a rendered 640x480 frame and reports its figures."""

from __future__ import annotations

from services.perception.bench import bench_segment
from tests.perception import scenes


def test_bench_segment_reports_median_and_stages():
    figures = bench_segment(repeats=2, scene=scenes.scene(("mug",), 0))
    assert figures["frame"] == "640x480" and figures["repeats"] == 2
    assert 0 < figures["min_ms"] <= figures["median_ms"] <= figures["max_ms"]
    assert {"segment", "normals", "regions", "crops", "total"} <= set(figures["stages_median_ms"])
    assert 0 < figures["points"] <= 3000 and figures["regions"] == 6  # five slabs and the handle on its side
