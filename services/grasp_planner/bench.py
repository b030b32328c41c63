"""Latency of the grasp stage (``plan_grasps``) on a synthetic single-view cloud, for ``aft-handover bench``."""

from __future__ import annotations

import statistics
import time

from services.grasp_planner.planning import PlannerConfig, plan_grasps
from services.grasp_planner.scorers import make_scorer
from services.grasp_planner.synthetic import box_on_table_query


def bench_plan_grasp(n_points: int = 3000, repeats: int = 5, scorer: str = "analytic") -> dict[str, float | int]:
    """Median wall time of ``plan_grasps`` (sampling, scoring, Eq. 1, IK of the top 10) on a 6 x 4 x 10 cm box
    seen from 45 degrees with ``n_points`` points and its lower half as the human area; the first run
    (imports, model loading) is a warm-up and is not counted."""
    query = box_on_table_query(n_points)
    grasp_scorer = make_scorer(scorer)

    def once() -> tuple[float, dict[str, float], int]:
        t0 = time.perf_counter()
        plan = plan_grasps(query, scorer=grasp_scorer, config=PlannerConfig(top_k=10))
        return (time.perf_counter() - t0) * 1e3, plan.timings_ms, len(plan.J)

    once()
    runs = [once() for _ in range(max(1, repeats))]
    stages = {k.replace("_ms", "_median_ms"): round(statistics.median(r[1][k] for r in runs), 1)
              for k in runs[0][1] if k != "total_ms"}
    return {"n_points": len(query.points), "repeats": len(runs),
            "median_ms": round(statistics.median(r[0] for r in runs), 1), "max_ms": round(max(r[0] for r in runs), 1),
            "n_grasps": runs[-1][2], **stages}
