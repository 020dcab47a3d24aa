"""The tactile flow space: tactile data in [0, 1] <-> the space the tactile flow runs in.

Absolute form (the paper's): ``x1 = 2 o - 1`` in [-1, 1], so standard-normal noise has the data's
scale. Residual form (``reference`` = the last reading ``o_t``, ttp_rl's default): ``x1 = 2 (o -
o_t)`` in [-2, 2], "no change" being the all-zeros chunk (see
:mod:`ttp_rl.objectives.flow_matching`). The loss maps its targets in, the sampler maps its result
back, and the model maps the clean chunks MPG anchors on; all three use these two functions.
"""

from __future__ import annotations

import torch

__all__ = ["tactile_to_flow", "tactile_from_flow"]


def tactile_to_flow(x: torch.Tensor, reference: torch.Tensor | None = None) -> torch.Tensor:
    """Tactile data in [0, 1] -> flow space: ``2 x - 1`` in [-1, 1], or with ``reference`` (the
    last reading ``[*B, hands, 351]``, broadcast over the chunk ``x [*B, K, hands, 351]``) the
    residual ``2 (x - reference)`` in [-2, 2]."""
    if reference is None:
        return x * 2.0 - 1.0
    return (x - reference.unsqueeze(-3)) * 2.0  # [*B, K, hands, 351]


def tactile_from_flow(y: torch.Tensor, reference: torch.Tensor | None = None) -> torch.Tensor:
    """Flow space -> tactile data units (inverse of :func:`tactile_to_flow`, not clipped)."""
    if reference is None:
        return (y + 1.0) * 0.5
    return reference.unsqueeze(-3) + y * 0.5  # [*B, K, hands, 351]
