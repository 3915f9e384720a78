"""The appendix's diversity measure of the experts: the mean |cosine| between their outputs."""

from __future__ import annotations

import torch

from rllib_moore.modules.precision import float32_under_autocast


@float32_under_autocast
def expert_cosine_similarity(u: torch.Tensor) -> torch.Tensor:
    """Mean |cos| over the k(k-1)/2 pairs of expert outputs u [B, k, d] -> [B] (0 for k = 1).

    The paper's appendix regulariser E_s[h(s)^T h(s) - I_k], with each expert's output normalised
    (a "cosine similarity loss"): the diagonal of the Gram matrix is then 1 and cancels I_k, and the
    k x k matrix is reduced to the mean absolute off-diagonal entry. The absolute value makes 0 the
    minimum, reached exactly when the outputs are orthogonal (MOORE's hard constraint); a signed sum
    would reward opposite experts (cos = -1), which are not diverse.
    """
    k = u.shape[1]
    if k < 2:
        return u.new_zeros(u.shape[0])
    un = torch.nn.functional.normalize(u, dim=-1, eps=1e-8)  # [B, k, d]
    gram = un @ un.transpose(1, 2)  # [B, k, k]
    i, j = torch.triu_indices(k, k, offset=1, device=u.device)  # the pairs i < j
    return gram[:, i, j].abs().mean(-1)
