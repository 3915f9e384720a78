"""Batched, differentiable Gram-Schmidt: the orthogonality constraint of MOORE."""

from __future__ import annotations

import torch

from rllib_moore.modules.precision import float32_under_autocast


@float32_under_autocast
def gram_schmidt(u: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Orthonormalise each sample's k expert outputs, expert 1 first.

    u: [B, k, d] -> v: [B, k, d] with v[b] @ v[b].T = I_k (k <= d); v is a view of a
    [k, B, d] tensor (each expert's vectors contiguous, as the experts compute them).
    v_i = u_i - sum_{j<i} <v_j, u_i> v_j, then v_i /= ||v_i||.

    Safe where the authors' code is not: the norm is taken as sqrt(max(||v||^2, eps^2)),
    so a zero or linearly dependent expert output gives finite values and finite gradients
    (a zero residual stays zero) instead of NaN.

    Under a bf16 autocast (learner_precision bf16) it runs in float32 on u cast to float32: bf16
    dot products (autocast's linalg.vecdot) leave v's rows orthogonal to ~1e-2 only.
    """
    basis: list[torch.Tensor] = []
    for u_i in u.unbind(1):  # [B, d] each; unbind's backward is one stack, not k zero-fills
        v = u_i
        for v_j in basis:
            v = v - torch.linalg.vecdot(v_j, u_i).unsqueeze(-1) * v_j
        inv_norm = torch.linalg.vecdot(v, v).clamp_min(eps * eps).rsqrt()  # [B]
        basis.append(v * inv_norm.unsqueeze(-1))
    return torch.stack(basis).transpose(0, 1)
