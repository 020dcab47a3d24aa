"""Fit the per-embodiment state and action-chunk normalisers on a training split.

One implementation for every recipe: the state statistics come from every frame of the split,
the action statistics from the chunks ``A_t`` as the loss sees them (optionally relative to the
state, :mod:`ttp_rl.spaces.delta`), over their valid (unpadded) steps.
"""

from __future__ import annotations

import torch

from ttp_rl import keys
from ttp_rl.data.samples import TactileChunkDataset
from ttp_rl.spaces import EMBODIMENTS, Normalizer
from ttp_rl.spaces.delta import delta_dims, to_delta

__all__ = ["fit_state_normalizer", "fit_chunk_normalizer"]


def fit_state_normalizer(ds: TactileChunkDataset, *, mode: str) -> Normalizer:
    """Statistics of ``STATE_KEY`` over every frame of ``ds``'s split (masked by its state mask)."""
    x, emb = ds.frame_values(keys.STATE_KEY)
    mask, _ = ds.frame_values(keys.STATE_MASK_KEY)
    return Normalizer.fit(x.double(), mask=mask, embodiment_ids=emb,
                          num_embodiments=len(EMBODIMENTS), mode=mode)


def fit_chunk_normalizer(
    ds: TactileChunkDataset,
    *,
    mode: str,
    delta: bool | torch.Tensor,
    max_samples: int | None = None,
    seed: int = 0,
    batch: int = 256,
) -> tuple[Normalizer, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Statistics of the action chunks of ``ds`` (raw: its own normaliser must not be set).

    Keyword Args:
        mode: a :data:`~ttp_rl.spaces.NORMALIZER_MODES` entry.
        delta: ``False`` (absolute chunks), ``True`` (relative to the state on
            ``action_mask & state_mask``) or a bool ``[200]`` mask of the dims made relative.
        max_samples: fit on a seeded random subset of this many samples (None: all of them).
        seed: the subset's seed.
        batch: samples gathered per call.

    Returns:
        ``(normalizer, x [M, 200], mask [M, 200], embodiment_id [M])``: the fitted normaliser and
        the valid chunk steps it was fitted on (for callers that adjust statistics).
    """
    n = len(ds)
    if max_samples is None or max_samples >= n:
        order = torch.arange(n)
    else:
        order = torch.randperm(n, generator=torch.Generator().manual_seed(seed))[:max_samples]
    xs, masks, ids = [], [], []
    for start in range(0, len(order), batch):
        b = ds.__getitems__(order[start:start + batch])
        chunk = b.get(keys.ACTION_CHUNK_KEY)  # [b, K, 200]
        if delta is True:
            dims = delta_dims(b.get(keys.ACTION_MASK_KEY), b.get(keys.STATE_MASK_KEY))
        elif delta is False:
            dims = None
        else:
            dims = delta
        if dims is not None:
            chunk = to_delta(chunk, b.get(keys.STATE_KEY), dims)
        valid = ~b.get(keys.ACTION_IS_PAD_KEY)  # [b, K]
        mask = b.get(keys.ACTION_MASK_KEY)[:, None].expand(chunk.shape)  # [b, K, 200]
        xs.append(chunk[valid])
        masks.append(mask[valid])
        ids.append(b.get(keys.EMBODIMENT_KEY)[:, None].expand(valid.shape)[valid])
    x, m, e = torch.cat(xs), torch.cat(masks), torch.cat(ids)
    norm = Normalizer.fit(x.double(), mask=m, embodiment_ids=e, num_embodiments=len(EMBODIMENTS),
                          mode=mode)
    return norm, x, m, e
