"""DiffusionNet (Sharp et al., TOG 2022) in torch, written from the paper's description.

Blocks of: learned spectral diffusion (one time per channel), spatial gradient features (a
complex-linear map of the tangent gradients, dotted with the gradients), a per-vertex MLP and a
residual. Inputs are batched ``(B, V, C)`` (or unbatched ``(V, C)``) with the operators of
:class:`ShapeTensors`; every shape in a batch shares V and k.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from services.transfer.operators import Operators, hks, wks

#: Input feature types and their channel counts.
INPUT_CHANNELS: dict[str, int] = {"xyz": 3, "hks": 16, "wks": 128}


def _sparse(m) -> torch.Tensor:
    """A scipy sparse (V, V) matrix as a torch CSR tensor, float32 (no COO round trip, no coalescing)."""
    csr = m.tocsr()
    if not csr.has_canonical_format:  # sorted, no duplicates; on a copy, the operators stay as they are
        csr = csr.copy()
        csr.sum_duplicates()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Sparse CSR tensor support is in beta")
        return torch.sparse_csr_tensor(torch.from_numpy(csr.indptr.astype(np.int64)),
                                       torch.from_numpy(csr.indices.astype(np.int64)),
                                       torch.from_numpy(csr.data.astype(np.float32)), csr.shape,
                                       check_invariants=False)


@dataclass
class ShapeTensors:
    """The operators of B shapes of equal V and k as torch tensors.

    ``mass`` (B, V); ``evals`` (B, k); ``evecs`` (B, V, k); ``grad_x``/``grad_y``: B sparse (V, V).
    """

    mass: torch.Tensor
    evals: torch.Tensor
    evecs: torch.Tensor
    grad_x: list[torch.Tensor]
    grad_y: list[torch.Tensor]

    @classmethod
    def from_operators(cls, ops: Sequence[Operators], k: int | None = None,
                       device: torch.device | str = "cpu") -> ShapeTensors:
        n_v = {o.n_vertices for o in ops}
        k = min(o.k for o in ops) if k is None else min(k, *(o.k for o in ops))
        if len(n_v) != 1:
            raise ValueError(f"shapes in one batch must share V, got {sorted(n_v)}")

        def stack(arrs: list[np.ndarray]) -> torch.Tensor:
            return torch.from_numpy(np.stack(arrs).astype(np.float32)).to(device)

        return cls(mass=stack([o.mass for o in ops]), evals=stack([o.evals[:k] for o in ops]),
                   evecs=stack([o.evecs[:, :k] for o in ops]),
                   grad_x=[_sparse(o.grad_x).to(device) for o in ops],
                   grad_y=[_sparse(o.grad_y).to(device) for o in ops])

    @property
    def evecs_trans(self) -> torch.Tensor:
        """(B, k, V) = Phi^T M, the projection onto the eigenbasis."""
        return (self.evecs * self.mass[..., None]).transpose(1, 2)


def input_features(kind: str, vertices: np.ndarray, ops: Operators) -> np.ndarray:
    """(V, C_in) float32 input features of type ``xyz`` (the given, normalised positions), ``hks``
    or ``wks`` (from the operators' eigenpairs)."""
    if kind == "xyz":
        return np.asarray(vertices, dtype=np.float32)
    if kind == "hks":
        return hks(ops.evals.astype(np.float64), ops.evecs.astype(np.float64)).astype(np.float32)
    if kind == "wks":
        return wks(ops.evals.astype(np.float64), ops.evecs.astype(np.float64), ops.mass.astype(np.float64),
                   INPUT_CHANNELS["wks"]).astype(np.float32)
    raise ValueError(f"unknown input type {kind!r}; one of {sorted(INPUT_CHANNELS)}")


class SpectralDiffusion(nn.Module):
    """Diffuse each channel for its own learned time t_c >= 0 in the truncated eigenbasis."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.time = nn.Parameter(torch.zeros(channels))

    def forward(self, x: torch.Tensor, shapes: ShapeTensors) -> torch.Tensor:
        with torch.no_grad():
            self.time.clamp_(min=1e-8)
        spec = shapes.evecs_trans @ x  # (B, k, C)
        decay = torch.exp(-shapes.evals[..., None] * self.time[None, None, :])
        return shapes.evecs @ (decay * spec)


class GradientFeatures(nn.Module):
    """tanh(Re(conj(g) * A g)) per channel, with g the tangent gradient and A complex-linear."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.a_re = nn.Linear(channels, channels, bias=False)
        self.a_im = nn.Linear(channels, channels, bias=False)

    def forward(self, gx: torch.Tensor, gy: torch.Tensor) -> torch.Tensor:
        b_re = self.a_re(gx) - self.a_im(gy)
        b_im = self.a_re(gy) + self.a_im(gx)
        return torch.tanh(gx * b_re + gy * b_im)


class DiffusionBlock(nn.Module):
    """x + MLP([x, diffuse(x), gradient features(diffuse(x))])."""

    def __init__(self, width: int, dropout: float = 0.5) -> None:
        super().__init__()
        self.diffusion = SpectralDiffusion(width)
        self.gradient = GradientFeatures(width)
        self.mlp = nn.Sequential(
            nn.Linear(3 * width, width), nn.ReLU(), nn.Dropout(dropout),
            nn.Linear(width, width), nn.ReLU(), nn.Dropout(dropout),
            nn.Linear(width, width),
        )

    def forward(self, x: torch.Tensor, shapes: ShapeTensors) -> torch.Tensor:
        xd = self.diffusion(x, shapes)
        gx = torch.stack([torch.sparse.mm(g, xd[b]) for b, g in enumerate(shapes.grad_x)])
        gy = torch.stack([torch.sparse.mm(g, xd[b]) for b, g in enumerate(shapes.grad_y)])
        return x + self.mlp(torch.cat([x, xd, self.gradient(gx, gy)], dim=-1))


class DiffusionNet(nn.Module):
    """Per-vertex features ``(B, V, C_in) -> (B, V, C_out)`` (unbatched ``(V, C)`` works too)."""

    def __init__(self, in_channels: int, out_channels: int = 128, width: int = 128, n_blocks: int = 4,
                 dropout: float = 0.5) -> None:
        super().__init__()
        self.first = nn.Linear(in_channels, width)
        self.blocks = nn.ModuleList([DiffusionBlock(width, dropout) for _ in range(n_blocks)])
        self.last = nn.Linear(width, out_channels)

    def forward(self, x: torch.Tensor, shapes: ShapeTensors) -> torch.Tensor:
        unbatched = x.dim() == 2
        if unbatched:
            x = x[None]
        if x.shape[0] != shapes.evecs.shape[0] or x.shape[1] != shapes.evecs.shape[1]:
            raise ValueError(f"features {tuple(x.shape)} do not match operators of "
                             f"{shapes.evecs.shape[0]} shapes x {shapes.evecs.shape[1]} vertices")
        x = self.first(x)
        for block in self.blocks:
            x = block(x, shapes)
        x = self.last(x)
        return x[0] if unbatched else x


def save_weights(path, model: DiffusionNet, arch: dict) -> None:
    """Write ``{"arch": arch, "state_dict": ...}``; ``arch`` holds the constructor arguments."""
    torch.save({"arch": dict(arch), "state_dict": model.state_dict()}, path)


def load_weights(path, device: torch.device | str = "cpu") -> tuple[DiffusionNet, dict]:
    """The model in ``eval()`` mode on ``device`` and its ``arch`` dict."""
    blob = torch.load(path, map_location=device, weights_only=True)
    arch = blob["arch"]
    model = DiffusionNet(in_channels=arch["in_channels"], out_channels=arch["out_channels"],
                         width=arch["width"], n_blocks=arch["n_blocks"], dropout=arch.get("dropout", 0.5))
    model.load_state_dict(blob["state_dict"])
    return model.to(device).eval(), arch
