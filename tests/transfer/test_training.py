"""Training runs end to end on analytic shapes, checkpoints, resumes and writes weights + metadata."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import torch

from services.transfer.diffusion_net import load_weights
from services.transfer.training import CONFIGS, LabelledShape, augment, train
from tests.transfer.shapes import icosphere, torus


def shapes() -> list[LabelledShape]:
    out = []
    for i, r in enumerate((1.0, 1.2, 0.9)):
        V, F = icosphere(2, radius=r)
        out.append(LabelledShape(f"ball{i}", "ball", V * [1.0, 1.0 + 0.1 * i, 1.0], F,
                                 (V[:, 2] > 0).astype(np.int64), ["low", "high"]))
        V, F = torus(24, 10, R=1.0, r=0.25 + 0.05 * i)
        out.append(LabelledShape(f"ring{i}", "ring", V, F, (V[:, 0] > 0).astype(np.int64), ["left", "right"]))
    return out


def test_train_checkpoints_resumes_and_writes_weights(tmp_path) -> None:
    config = dataclasses.replace(CONFIGS["tiny"], iterations=3, val_every=2, views_per_shape=1)
    data = shapes()
    meta = train(config, tmp_path / "out", seed=1, shapes=data, checkpoint_dir=tmp_path / "ck",
                 cache_root=tmp_path / "cache")
    assert (tmp_path / "ck" / "checkpoint.pt").exists()
    assert meta["data"]["n_meshes"] == 6 and meta["config"]["name"] == "tiny"
    assert len(meta["metrics"]["history"]) == 2 and 0 <= meta["metrics"]["best"]["val_accuracy"] <= 1
    on_disk = json.loads((tmp_path / "out" / "transfer_xyz.json").read_text())
    assert on_disk["data"]["hash"] == meta["data"]["hash"]
    model, arch = load_weights(tmp_path / "out" / "transfer_xyz.pt")
    assert arch["input_type"] == "xyz" and arch["k_eig"] == config.k_eig and not model.training
    more = train(dataclasses.replace(config, iterations=5), tmp_path / "out", seed=1, shapes=data,
                 checkpoint_dir=tmp_path / "ck", cache_root=tmp_path / "cache", resume=True)
    assert more["timing"]["resumed_from"] == 3
    assert [h["iteration"] for h in more["metrics"]["history"]] == [2, 3, 4, 5]


def test_augmentation_is_a_bounded_perturbation() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 3))
    y = augment(x, CONFIGS["small"], rng)
    assert y.shape == x.shape and not np.allclose(x, y)
    assert np.abs(np.linalg.norm(y, axis=1) - np.linalg.norm(x, axis=1)).max() < 0.5
    torch.testing.assert_close(torch.tensor(np.linalg.norm(y, axis=1).mean()),
                               torch.tensor(np.linalg.norm(x, axis=1).mean()), rtol=0.12, atol=0)
