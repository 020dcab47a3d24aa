"""The tactile proxy of benchmarks without touch: ``o_proxy_t = padding(s_t - a_{t-1})``.

Paper, Sec. "Simulation Environment Experiments": "we use the difference between last action and
current proprioceptive state as tactile proxy during post-training ... with zero-padding due to
mismatch between D_act = 200 and D_tac = 351". ttp_rl implements exactly that definition.
"""

from __future__ import annotations

import torch

from ttp_rl.keys import ACTION_DIM, HAND_NAMES, NUM_HANDS, NUM_TAXELS
from ttp_rl.spaces.tactile import check_tensor

__all__ = ["tactile_proxy", "tactile_proxy_hands", "PROXY_HAND"]

#: The hand whose tactile row carries the proxy in :func:`tactile_proxy_hands`.
PROXY_HAND: str = "right"


def tactile_proxy(state: torch.Tensor, prev_action: torch.Tensor) -> torch.Tensor:
    """The paper's tactile proxy ``o_proxy_t = padding(s_t - a_{t-1})``.

    Exactly the paper's definition (Sec. "Simulation Environment Experiments"): the difference
    between the current unified state and the previous unified action, zero-padded from
    ``D_act = 200`` to ``D_tac = 351`` (dims 200..350 are 0). Unlike real tactile readings it is
    NOT in [0, 1] (it is a signed tracking error in the normalised action space), so
    ``validate_ttp_tensordict``'s [0, 1] check does not hold for proxy rows.

    Args:
        state: float ``[*B, 200]`` unified state ``s_t``.
        prev_action: float ``[*B, 200]`` unified action ``a_{t-1}`` (at ``t = 0`` the caller
            chooses, e.g. ``a_{-1} = s_0`` which gives a zero proxy).

    Returns:
        float ``[*B, 351]``.
    """
    check_tensor("state", state, (ACTION_DIM,), expected=f"[*B, {ACTION_DIM}]")
    check_tensor("prev_action", prev_action, (ACTION_DIM,), expected=f"[*B, {ACTION_DIM}]")
    if state.shape != prev_action.shape:
        raise ValueError(
            f"prev_action shape {list(prev_action.shape)} differs from state shape "
            f"{list(state.shape)} (expected [*B, {ACTION_DIM}] for both)"
        )
    diff = state - prev_action  # [*B, 200]
    return torch.nn.functional.pad(diff, (0, NUM_TAXELS - ACTION_DIM))  # [*B, 351]


def tactile_proxy_hands(
    state: torch.Tensor, prev_action: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The proxy laid out on the ``hands`` axis: the :data:`PROXY_HAND` (right) row carries it.

    Returns:
        ``(tactile, available)``: float ``[*B, hands, 351]`` with the proxy in the right hand's row
        and zeros in the left's, and bool ``[*B, hands]`` True only for the right hand (the left
        row is "no data"; losses must mask it out through ``TACTILE_AVAILABLE_KEY``).
    """
    proxy = tactile_proxy(state, prev_action)  # [*B, 351]
    hand = HAND_NAMES.index(PROXY_HAND)
    tactile = proxy.new_zeros((*proxy.shape[:-1], NUM_HANDS, NUM_TAXELS))  # [*B, hands, 351]
    tactile[..., hand, :] = proxy
    available = torch.zeros((*proxy.shape[:-1], NUM_HANDS), dtype=torch.bool, device=proxy.device)
    available[..., hand] = True
    return tactile, available
