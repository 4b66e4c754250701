"""The CSDW training loss (paper eq. 7).

``L(theta) = 1/(B*H) * sum_b sum_n w[i_b, q_bn] * l_bn(theta)``

``l_bn`` is the per-target flow-matching error of target ``n`` of example ``b``
averaged over its action coordinates; ``w[i_b, q_bn]`` the frame weight of the
frame that target supervises (so a target keeps its weight in every chunk that
contains it). Padded targets past the episode end get weight 0. The sum is
divided by ``B*H``, the ordinary mean: **no** renormalisation by the weights'
sum or mean (the paper does this on purpose: the weights change both the
allocation of supervision and the overall loss scale). Weights get no gradient.
With all weights 1 this is exactly the unweighted (Command / State / Hybrid) loss.
"""

from __future__ import annotations

import torch
from torch import Tensor


def weighted_flow_loss(
    per_target: Tensor, weights: Tensor | None = None, is_pad: Tensor | None = None
) -> Tensor:
    """Eq. 7 from per-target losses.

    Args:
        per_target: ``(B, H)`` per-target losses ``l_bn`` (already averaged over coordinates).
        weights: ``(B, H)`` target weights ``w[i_b, q_bn]``; None = all 1 (unweighted settings).
        is_pad: ``(B, H)`` bool, True for targets past the episode end (masked out).

    Returns:
        The scalar loss ``sum(w * mask * l) / (B * H)``.
    """
    if per_target.ndim != 2:
        raise ValueError(f"per_target must be (B, H), got {tuple(per_target.shape)}")
    w = torch.ones_like(per_target) if weights is None else weights.detach().to(per_target.dtype)
    if w.shape != per_target.shape:
        raise ValueError(
            f"weights {tuple(w.shape)} must match per_target {tuple(per_target.shape)}"
        )
    if is_pad is not None:
        w = torch.where(is_pad.to(torch.bool), torch.zeros_like(w), w)
    return (w * per_target).sum() / per_target.numel()
