"""Latency of the transfer stage on one query cloud: alignment, operators, network, lookup."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from database.weights import trained_weights


def bench_transfer(n_points: int = 3000, repeats: int = 3, weights: Path | None = None,
                   device: str = "cpu", threads: int | None = None, cache_root: Path | None = None) -> dict:
    """Median milliseconds per step over ``repeats`` transfers of a ``n_points`` partial view of a
    procedural hammer onto another hammer (exemplar descriptors computed once, outside the timing)."""
    import torch

    from services.transfer.alignment import part_centres
    from services.transfer.evaluation import EXEMPLAR_SEED, TEST_SEED, human_part, part_mapping, render_partial
    from services.transfer.pipeline import Transferer
    from services.transfer.training import generated_shape
    from shared.threads import thread_budget

    torch.set_num_threads(thread_budget(threads=threads))
    weights = weights or trained_weights()
    exemplar = generated_shape("hammer", EXEMPLAR_SEED, cache_root)
    query = generated_shape("hammer", TEST_SEED, cache_root)
    t = Transferer(weights, device=device)
    area = exemplar.part_labels == exemplar.part_names.index(human_part(exemplar.part_names))
    t.add_exemplar("hammer", "hammer", exemplar.part_names, exemplar.vertices, exemplar.faces,
                   exemplar.part_labels, area.astype(np.float32), area)
    rng = np.random.default_rng(0)
    points, nearest, eye = render_partial(query, rng, n_points, image=(320, 240))
    centres = part_centres(points, query.part_labels[nearest], query.part_names)
    pairs = part_mapping(query.part_names, exemplar.part_names)
    runs = []
    for _ in range(repeats + 1):  # the first run warms up torch
        t0 = time.perf_counter()
        res = t.transfer(points, "hammer", pairs=pairs, query_centres=centres, camera_position=eye)
        runs.append({**res.timings_ms, "wall": (time.perf_counter() - t0) * 1000})
    runs = runs[1:]
    steps = ("alignment", "operators", "network", "lookup", "total")
    return {"n_points": len(points), "repeats": repeats, "device": device, "model": t.model_name,
            "k_eig": t.k_eig, "torch_threads": torch.get_num_threads(),
            "median_ms": {k: round(float(np.median([r[k] for r in runs])), 1) for k in steps},
            "operators_network_lookup_ms": round(float(np.median(
                [r["operators"] + r["network"] + r["lookup"] for r in runs])), 1)}
