"""DiffusionNet shape handling and the functional-map layer and losses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.transfer.diffusion_net import DiffusionNet, ShapeTensors, input_features, load_weights, save_weights
from services.transfer.fmaps import (
    bijectivity_loss,
    contrastive_loss,
    coupling_loss,
    orthogonality_loss,
    regularised_fmap,
    sinkhorn,
)
from services.transfer.operators import compute_operators
from tests.transfer.shapes import icosphere, torus


@pytest.fixture(scope="module")
def sphere_ops():
    V, F = icosphere(2)
    return V, compute_operators(V, F, k_eig=16), compute_operators(V, None, k_eig=16)


@pytest.mark.parametrize("kind", ["xyz", "hks", "wks"])
def test_any_input_type_gives_per_vertex_features(sphere_ops, kind: str) -> None:
    V, mesh, _ = sphere_ops
    x = torch.from_numpy(input_features(kind, V, mesh))
    net = DiffusionNet(x.shape[1], out_channels=8, width=16, n_blocks=2).eval()
    out = net(x, ShapeTensors.from_operators([mesh]))
    assert out.shape == (len(V), 8) and torch.isfinite(out).all()


def test_any_vertex_count_and_batches(sphere_ops) -> None:
    torch.manual_seed(0)
    net = DiffusionNet(3, out_channels=5, width=8, n_blocks=1).eval()
    for V, F in (icosphere(1), torus(12, 6)):
        ops = compute_operators(V, F, k_eig=10)
        out = net(torch.from_numpy(V.astype(np.float32)), ShapeTensors.from_operators([ops]))
        assert out.shape == (len(V), 5)
    V, mesh, cloud = sphere_ops
    batch = ShapeTensors.from_operators([mesh, cloud])
    x = torch.from_numpy(np.stack([V, V]).astype(np.float32))
    out = net(x, batch)
    assert out.shape == (2, len(V), 5)
    single = net(x[1], ShapeTensors.from_operators([cloud]))
    torch.testing.assert_close(out[1], single, atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="share V"):
        ShapeTensors.from_operators([mesh, compute_operators(*icosphere(1), k_eig=10)])
    with pytest.raises(ValueError, match="do not match"):
        net(x[:, :10], batch)


def test_starts_as_identity_diffusion_and_trains(sphere_ops) -> None:
    V, mesh, _ = sphere_ops
    net = DiffusionNet(3, out_channels=4, width=8, n_blocks=1)
    shapes = ShapeTensors.from_operators([mesh])
    x = torch.from_numpy(V.astype(np.float32))
    x8 = x.repeat(1, 3)[:, :8]
    diffused = net.blocks[0].diffusion(x8[None], shapes)[0]
    # time 1e-8: diffusion = projection on the first 16 eigenfunctions (the sphere's l <= 3), xyz in span
    torch.testing.assert_close(diffused, x8, atol=1e-2, rtol=1e-2)
    out = net(x, shapes)
    out.pow(2).mean().backward()
    assert net.blocks[0].diffusion.time.grad is not None


def test_weights_round_trip(tmp_path, sphere_ops) -> None:
    V, mesh, _ = sphere_ops
    arch = {"in_channels": 3, "out_channels": 4, "width": 8, "n_blocks": 1, "input_type": "xyz", "k_eig": 16}
    net = DiffusionNet(3, 4, 8, 1).eval()
    save_weights(tmp_path / "w.pt", net, arch)
    loaded, arch2 = load_weights(tmp_path / "w.pt")
    x = torch.from_numpy(V.astype(np.float32))
    s = ShapeTensors.from_operators([mesh])
    torch.testing.assert_close(loaded(x, s), net(x, s))
    assert arch2 == arch


def test_fmap_of_identical_features_on_same_shape_is_near_identity(sphere_ops) -> None:
    V, mesh, _ = sphere_ops
    s = ShapeTensors.from_operators([mesh])
    feats = torch.from_numpy(input_features("hks", V, mesh))[None]
    feats = torch.cat([feats, torch.from_numpy(V.astype(np.float32))[None]], dim=-1)
    C = regularised_fmap(feats, feats, s.evals, s.evals, s.evecs_trans, s.evecs_trans, lam=1e-3)
    assert C.shape == (1, 16, 16)
    # the constant function maps to itself and C is near-orthogonal
    assert abs(float(C[0, 0, 0]) - 1.0) < 0.05
    assert float(orthogonality_loss(C, C)) < 1.0
    assert float(bijectivity_loss(C, C)) < 1.0


def test_sinkhorn_is_doubly_stochastic_and_recovers_a_permutation() -> None:
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(30, 16, generator=g)
    perm = torch.randperm(30, generator=g)
    P = sinkhorn((feats[perm] @ feats.T)[None], n_iter=10, temperature=0.2)[0]
    torch.testing.assert_close(P.sum(dim=1), torch.ones(30))
    assert (P.sum(dim=0) - 1).abs().max() < 0.1  # 10 rounds: columns nearly normalised
    assert torch.equal(P.argmax(dim=1), perm)


def test_coupling_and_contrastive_losses_vanish_at_the_truth(sphere_ops) -> None:
    _, mesh, _ = sphere_ops
    s = ShapeTensors.from_operators([mesh])
    n = mesh.n_vertices
    identity_map = torch.eye(n)[None]
    C = torch.eye(16)[None]
    assert float(coupling_loss(C, identity_map, s.evecs, s.evecs)) < 1e-8
    feats = torch.eye(n)
    low = contrastive_loss(feats, feats, torch.arange(n), tau=0.07)
    high = contrastive_loss(feats, feats.flip(0), torch.arange(n), tau=0.07)
    assert float(low) < 1e-3 < float(high)
    C_req = torch.eye(16, requires_grad=True)
    Pi = (identity_map * 0.5).requires_grad_(True)
    coupling_loss(C_req[None], Pi, s.evecs, s.evecs).backward()
    assert C_req.grad is None  # the functional map is a detached pseudo-label
    assert Pi.grad is not None and float(Pi.grad.abs().sum()) > 0
