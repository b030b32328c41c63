"""Functional maps: the regularised solver, Sinkhorn soft point maps and the training losses.

Conventions: ``C_xy`` (k, k) maps spectral coefficients of functions on x to those on y
(``C_xy A ~ B`` with ``A = Phi_x^+ F_x``); ``Pi_yx`` (V_y, V_x) transfers pointwise functions from x
to y, so ``Pi_yx Phi_x ~ Phi_y C_xy``. Every function takes a batch dimension first.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def resolvent_mask(evals_x: torch.Tensor, evals_y: torch.Tensor, gamma: float = 0.5) -> torch.Tensor:
    """(B, k_y, k_x) Laplacian-commutativity penalty in resolvent form (i: y, j: x)."""
    scale = torch.maximum(evals_x.max(dim=-1).values, evals_y.max(dim=-1).values).clamp(min=1e-12)
    mx = (evals_x / scale[:, None]) ** gamma
    my = (evals_y / scale[:, None]) ** gamma
    re_x, im_x = mx / (mx**2 + 1), 1 / (mx**2 + 1)
    re_y, im_y = my / (my**2 + 1), 1 / (my**2 + 1)
    return (re_y[:, :, None] - re_x[:, None, :]) ** 2 + (im_y[:, :, None] - im_x[:, None, :]) ** 2


def regularised_fmap(feat_x: torch.Tensor, feat_y: torch.Tensor, evals_x: torch.Tensor, evals_y: torch.Tensor,
                     evecs_trans_x: torch.Tensor, evecs_trans_y: torch.Tensor, lam: float = 100.0,
                     gamma: float = 0.5) -> torch.Tensor:
    """C_xy = argmin ||C A - B||^2 + lam * sum_ij C_ij^2 D_ij, solved row by row in closed form.

    ``feat_*`` (B, V_*, C); ``evals_*`` (B, k); ``evecs_trans_*`` (B, k, V_*). Returns (B, k, k).
    """
    A = evecs_trans_x @ feat_x
    Bc = evecs_trans_y @ feat_y
    D = resolvent_mask(evals_x, evals_y, gamma)
    AAt = A @ A.transpose(1, 2)  # (B, k, k)
    BAt = Bc @ A.transpose(1, 2)  # (B, k, k): row i is the right-hand side of C's row i
    lhs = AAt[:, None] + lam * torch.diag_embed(D)  # (B, k, k, k)
    return torch.linalg.solve(lhs, BAt[..., None])[..., 0]


def sinkhorn(similarity: torch.Tensor, n_iter: int = 10, temperature: float = 0.2) -> torch.Tensor:
    """Soft permutation (B, N, M) from similarities (B, N, M): log-domain Sinkhorn, ``n_iter`` rounds of
    column then row normalisation of ``similarity / temperature`` (rows sum to 1)."""
    log_p = similarity / temperature
    for _ in range(n_iter):
        log_p = log_p - torch.logsumexp(log_p, dim=-2, keepdim=True)
        log_p = log_p - torch.logsumexp(log_p, dim=-1, keepdim=True)
    return torch.exp(log_p)


def _frobenius(x: torch.Tensor) -> torch.Tensor:
    return (x**2).sum(dim=(-2, -1)).mean()


def bijectivity_loss(C_xy: torch.Tensor, C_yx: torch.Tensor) -> torch.Tensor:
    """||C_xy C_yx - I||^2 + ||C_yx C_xy - I||^2."""
    eye = torch.eye(C_xy.shape[-1], device=C_xy.device)
    return _frobenius(C_xy @ C_yx - eye) + _frobenius(C_yx @ C_xy - eye)


def orthogonality_loss(C_xy: torch.Tensor, C_yx: torch.Tensor) -> torch.Tensor:
    """||C_xy^T C_xy - I||^2 + ||C_yx^T C_yx - I||^2."""
    eye = torch.eye(C_xy.shape[-1], device=C_xy.device)
    return (_frobenius(C_xy.transpose(1, 2) @ C_xy - eye)
            + _frobenius(C_yx.transpose(1, 2) @ C_yx - eye))


def coupling_loss(C_xy: torch.Tensor, Pi_yx: torch.Tensor, evecs_x: torch.Tensor,
                  evecs_y: torch.Tensor) -> torch.Tensor:
    """||Phi_y C_xy - Pi_yx Phi_x||^2 with C_xy detached (the functional map is the pseudo-label).

    ``evecs_x`` (B, V_x, k), ``evecs_y`` (B, V_y, k), ``Pi_yx`` (B, V_y, V_x)."""
    return _frobenius(evecs_y @ C_xy.detach() - Pi_yx @ evecs_x)


def contrastive_loss(feat_mesh: torch.Tensor, feat_cloud: torch.Tensor, index: torch.Tensor,
                     tau: float = 0.07) -> torch.Tensor:
    """Cross-modal InfoNCE: each cloud point's feature (P, C) against all mesh vertex features (V, C);
    the target is its own vertex ``index`` (P,). Features are L2-normalised."""
    logits = F.normalize(feat_cloud, dim=-1) @ F.normalize(feat_mesh, dim=-1).T / tau
    return F.cross_entropy(logits, index)


def nearest_neighbours(query: torch.Tensor, reference: torch.Tensor, k: int = 1,
                       chunk: int = 4096) -> torch.Tensor:
    """(N, k) indices of the ``k`` nearest rows of ``reference`` (M, C) for each row of ``query`` (N, C)."""
    out = []
    for start in range(0, query.shape[0], chunk):
        d = torch.cdist(query[start:start + chunk], reference)
        out.append(d.topk(min(k, reference.shape[0]), dim=1, largest=False).indices)
    return torch.cat(out)
