"""Action chunks relative to the current state (openpi's ``DeltaActions``, on unified dims).

``delta = chunk - state`` on the dims that are both in the action and in the state of the sample
(``action_mask & state_mask``, e.g. a human hand's wrist pose and theta), unchanged elsewhere. The
model then learns the motion over the chunk rather than the absolute pose, whose range (the
whole workspace) is far wider than a chunk's motion: after normalisation the same sampling error
is a much smaller error in metres. Holding still is ``delta = 0``. The paper does not say whether
TTP's actions are absolute or relative; ttp_rl's pre-training recipe uses deltas by default
(``data.delta_actions``) and says so in the checkpoint.

Shapes: ``chunk [*B, K, 200]``, ``state [*B, 200]``, masks bool ``[*B, 200]``.
"""

from __future__ import annotations

import torch

__all__ = ["delta_dims", "to_delta", "from_delta"]


def delta_dims(action_mask: torch.Tensor, state_mask: torch.Tensor) -> torch.Tensor:
    """The dims made relative: ``[*B, 200]`` bool, ``action_mask & state_mask``."""
    if action_mask.shape != state_mask.shape:
        raise ValueError(f"action_mask {list(action_mask.shape)} and state_mask "
                         f"{list(state_mask.shape)} must have the same shape [*B, 200]")
    return action_mask & state_mask


def to_delta(chunk: torch.Tensor, state: torch.Tensor, dims: torch.Tensor) -> torch.Tensor:
    """``chunk - state`` on ``dims`` (``[*B, 200]`` bool), ``chunk`` elsewhere."""
    if chunk.shape[:-2] != state.shape[:-1] or chunk.shape[-1] != state.shape[-1]:
        raise ValueError(f"chunk {list(chunk.shape)} must be [*B, K, D] for state {list(state.shape)} [*B, D]")
    return chunk - (state * dims).unsqueeze(-2)


def from_delta(delta: torch.Tensor, state: torch.Tensor, dims: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`to_delta`."""
    return delta + (state * dims).unsqueeze(-2)


class StateActionTransform:
    """The training samples' state/action transform: optional deltas, then per-embodiment
    normalisation (``state`` and ``chunk`` keys of :mod:`ttp_rl.keys`), in place on a batch.

    A callable for :class:`ttp_rl.data.samples.TactileChunkDataset`'s ``normalizer`` argument
    (picklable, so DataLoader workers can use it); :meth:`restore_chunk` maps a normalised
    (delta) chunk back to absolute raw units.

    Keyword Args:
        state_normalizer / action_normalizer: :class:`~ttp_rl.spaces.Normalizer` s (the action
            one fitted on deltas when ``delta`` is True).
        delta: make the chunk relative to the state (:func:`to_delta`).
    """

    def __init__(self, *, state_normalizer, action_normalizer, delta: bool) -> None:
        self.state_normalizer = state_normalizer
        self.action_normalizer = action_normalizer
        self.delta = delta

    def __call__(self, batch):
        from ttp_rl import keys

        ids = batch.get(keys.EMBODIMENT_KEY)
        state = batch.get(keys.STATE_KEY)
        chunk = batch.get(keys.ACTION_CHUNK_KEY)
        if self.delta:
            dims = delta_dims(batch.get(keys.ACTION_MASK_KEY), batch.get(keys.STATE_MASK_KEY))
            chunk = to_delta(chunk, state, dims)
        batch.set(keys.ACTION_CHUNK_KEY, self.action_normalizer.normalize(chunk, ids))
        batch.set(keys.STATE_KEY, self.state_normalizer.normalize(state, ids))
        return batch

    def restore_chunk(self, chunk, *, state_raw, embodiment_id, dims):
        """A normalised chunk ``[*B, K, 200]`` back in absolute raw units."""
        chunk = self.action_normalizer.denormalize(chunk, embodiment_id)
        return from_delta(chunk, state_raw, dims) if self.delta else chunk
