"""A resumable, rank-aware, seeded order of training samples.

Epoch ``e`` visits a permutation drawn from ``seed + e``; rank ``r`` of ``W`` takes every ``W``-th
sample of it. The order is a pure function of (seed, position), so a run resumed at step ``N``
starts exactly where the uninterrupted run was (``start_batch = N``) without replaying the data,
and no global RNG is touched (the training stream stays bit-identical).
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler

__all__ = ["ResumableBatchOrder"]


class ResumableBatchOrder(Sampler[list[int]]):
    """Infinite batch sampler (for ``DataLoader(batch_sampler=...)``).

    Keyword Args:
        num_samples: dataset length.
        batch_size: samples per batch on this rank.
        seed: base seed of the permutations.
        rank / world_size: this process's share (from :class:`~ttp_rl.train.distributed.DistInfo`).
        start_batch: how many batches this rank has already consumed (resume position).

    Examples:
        >>> order = ResumableBatchOrder(num_samples=10, batch_size=4, seed=0)
        >>> it = iter(order); first = [next(it) for _ in range(3)]
        >>> resumed = iter(ResumableBatchOrder(num_samples=10, batch_size=4, seed=0, start_batch=2))
        >>> next(resumed) == first[2]
        True
    """

    def __init__(
        self,
        *,
        num_samples: int,
        batch_size: int,
        seed: int,
        rank: int = 0,
        world_size: int = 1,
        start_batch: int = 0,
    ) -> None:
        if num_samples < batch_size * world_size:
            raise ValueError(
                f"the dataset has {num_samples} samples, fewer than one global batch "
                f"(batch_size {batch_size} x world_size {world_size})"
            )
        self.num_samples = num_samples
        self.batch_size = batch_size
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.start_batch = start_batch
        # samples per epoch per rank, trimmed so that every rank sees the same count
        self.per_rank = num_samples // world_size

    def _epoch_indices(self, epoch: int) -> torch.Tensor:
        g = torch.Generator().manual_seed(self.seed + 1_000_003 * epoch)
        perm = torch.randperm(self.num_samples, generator=g)
        return perm[self.rank : self.per_rank * self.world_size : self.world_size]

    def __iter__(self) -> Iterator[list[int]]:
        pos = self.start_batch * self.batch_size  # samples consumed by this rank so far
        epoch, offset = divmod(pos, self.per_rank)
        indices = self._epoch_indices(epoch)
        batch: list[int] = []
        while True:
            if offset >= self.per_rank:
                epoch, offset = epoch + 1, 0
                indices = self._epoch_indices(epoch)
            take = min(self.batch_size - len(batch), self.per_rank - offset)
            batch.extend(indices[offset : offset + take].tolist())
            offset += take
            if len(batch) == self.batch_size:
                yield batch
                batch = []

    def __len__(self) -> int:  # an epoch's worth of batches (the iterator itself never ends)
        return self.per_rank // self.batch_size
