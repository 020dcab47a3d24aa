"""Training samples: images, instruction, s_t, strided tactile history, A_t and O_t^+ for a frame t.

For every frame ``t`` of every episode of the split, :class:`TactileChunkDataset` yields the
layout of :mod:`ttp_rl.keys` (the paper's formulation, Sec. "Problem formulation"):

- ``IMAGE_KEY`` uint8 ``[V, 3, H, W]``; ``STATE_KEY`` / ``STATE_MASK_KEY`` ``[200]`` (s_t);
- ``TACTILE_KEY`` ``[2, 351]`` (o_t), ``TACTILE_AVAILABLE_KEY`` bool ``[2]``;
- ``TACTILE_HISTORY_KEY`` ``[L, 2, 351]`` = ``[o_{t-d(L-1)}, ..., o_{t-d}, o_t]`` and
  ``TACTILE_HISTORY_IS_PAD_KEY`` bool ``[L]`` (True before the episode start; padded entries
  repeat the episode's first frame, :func:`ttp_rl.spaces.history.strided_history`);
- ``ACTION_CHUNK_KEY`` ``[K, 200]`` = ``A_t = [a_t, ..., a_{t+K-1}]``, ``ACTION_MASK_KEY`` ``[200]``
  (frame t's action mask), ``TACTILE_CHUNK_KEY`` ``[K, 2, 351]`` = ``O_t^+ = [o_t, ..., o_{t+K-1}]``,
  and ``ACTION_IS_PAD_KEY`` bool ``[K]``: True for steps past the episode end, whose values
  repeat the episode's LAST frame (for both chunks);
- ``EMBODIMENT_KEY`` long ``[]``, ``INSTRUCTION_KEY`` str (NonTensorData), ``EPISODE_KEY`` and
  ``FRAME_KEY`` long ``[]`` (the dataset's episode index and t, for metrics).

Defaults are the paper's pre-training values (Table "Hyperparameters": chunk K = 32, history
L = 4, stride d = 8); post-training uses 8 / 2 / 1 (sim) and 24 / 4 / 4 (real robot).
Frames come from the memory-mapped cache of :mod:`ttp_rl.data.cache`; a batch is gathered with
one vectorised index per key (:meth:`TactileChunkDataset.__getitems__` returns a stacked
``[B]`` TensorDict), and :func:`make_dataloader` feeds batches with worker processes.

>>> ds = TactileChunkDataset("path/to/dataset", chunk=8, history=2, stride=1)  # doctest: +SKIP
>>> batch = ds.__getitems__([0, 5, 9])                                        # doctest: +SKIP
>>> batch["vla_action", "chunk"].shape                                          # doctest: +SKIP
torch.Size([3, 8, 200])
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Mapping, Sequence

import torch
from tensordict import NonTensorStack, TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch.utils.data import DataLoader, Dataset

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.cache import FrameCache, open_frame_cache
from ttp_rl.data.native import NativeView, is_native
from ttp_rl.data.reader import open_dataset
from ttp_rl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    ACTION_MASK_KEY,
    EMBODIMENT_KEY,
    EPISODE_KEY,
    FRAME_KEY,
    IMAGE_KEY,
    INSTRUCTION_KEY,
    STATE_KEY,
    STATE_MASK_KEY,
    TACTILE_AVAILABLE_KEY,
    TACTILE_CHUNK_KEY,
    TACTILE_HISTORY_IS_PAD_KEY,
    TACTILE_HISTORY_KEY,
    TACTILE_KEY,
)
from ttp_rl.spaces.history import history_indices

__all__ = ["TactileChunkDataset", "split_episodes", "make_dataloader", "collate_batch"]

log = logging.getLogger(__name__)


#: the seed of the test split's draw: fixed, so every run seed (and every ablation) is scored on
#: the same held-out episodes
TEST_SPLIT_SEED = 7919


def split_episodes(
    num_episodes: int, *, split: str, val_fraction: float, fraction: float = 1.0, seed: int = 0,
    test_fraction: float = 0.0,
) -> list[int]:
    """The episode indices of a split, deterministic for ``seed``.

    With ``test_fraction > 0``, a permutation seeded with :data:`TEST_SPLIT_SEED` (not ``seed``)
    first puts ``round(test_fraction * E)`` episodes (at least one) in ``"test"``: the same
    held-out episodes whatever the run's seed, which no tuning looks at. Of the others, a
    ``seed``-ed permutation puts the first ``round(val_fraction * E')`` (at least one when
    ``val_fraction > 0`` and ``E' >= 2``) in ``"val"`` and the rest in ``"train"``; ``fraction``
    then keeps a uniformly drawn subset of the TRAIN episodes (the data-scaling ablation; at
    least one). No episode is in two splits; ``test_fraction=0`` gives the splits of before.
    """
    if split not in ("train", "val", "test"):
        raise ValueError(f"split must be 'train', 'val' or 'test', got {split!r}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction!r}")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
    if not 0.0 <= test_fraction < 1.0 or test_fraction + val_fraction >= 1.0:
        raise ValueError(f"test_fraction must be in [0, 1) with val_fraction + test_fraction < 1, "
                         f"got test_fraction={test_fraction!r}, val_fraction={val_fraction!r}")
    if split == "test" and test_fraction == 0.0:
        raise ValueError("split 'test' needs test_fraction > 0")
    rest = list(range(num_episodes))
    if test_fraction > 0:
        held = torch.randperm(num_episodes,
                              generator=torch.Generator().manual_seed(TEST_SPLIT_SEED)).tolist()
        n_test = min(max(round(test_fraction * num_episodes), 1), num_episodes - 1)
        if split == "test":
            return sorted(held[:n_test])
        rest = sorted(held[n_test:])
    gen = torch.Generator().manual_seed(seed)
    perm = [rest[i] for i in torch.randperm(len(rest), generator=gen).tolist()]
    num_episodes = len(rest)
    n_val = round(val_fraction * num_episodes)
    if val_fraction > 0 and num_episodes >= 2:
        n_val = min(max(n_val, 1), num_episodes - 1)
    val, train = perm[:n_val], perm[n_val:]
    if split == "val":
        return sorted(val)
    if fraction < 1.0:
        keep = max(1, round(fraction * len(train)))
        sub = torch.randperm(len(train), generator=torch.Generator().manual_seed(seed + 1))[:keep]
        train = [train[i] for i in sub.tolist()]
    return sorted(train)


class TactileChunkDataset(Dataset):
    """Map-style dataset of per-frame training samples (see the module docstring for the layout).

    Args:
        root: the LeRobot dataset folder.

    Keyword Args:
        chunk: action/tactile chunk length K.
        history: tactile history length L.
        stride: tactile history stride d.
        image_size: ``(H, W)`` of the returned images (frames are resized once, in the cache).
        cameras: video features in ``V`` order (default: all of the dataset's).
        split: ``"train"``, ``"val"`` or ``"test"`` (by episode, see :func:`split_episodes`).
        val_fraction: share of episodes held out for validation.
        test_fraction: share of episodes held out for testing (drawn with a fixed seed).
        fraction: share of train episodes kept (data-scaling ablation).
        normalizer: applied to each batch: either a mapping key -> normaliser with
            ``normalize(x, embodiment_id)`` (e.g. ``{STATE_KEY: state_norm, ACTION_CHUNK_KEY:
            action_norm}`` with :class:`ttp_rl.spaces.normalizer.Normalizer`), or a callable
            ``TensorDict [B] -> TensorDict [B]``.
        cache_dir: where the frame cache lives (default ``<root>/.ttp_rl_cache``).
        seed: seed of the split and the subset.
        skip_bad_episodes: leave out (and log) corrupt episodes instead of raising.
        native: the dataset is a native LeRobot one, read through
            :class:`~ttp_rl.data.native.NativeView` with these keyword arguments
            (``embodiment``, and optionally ``state``, ``action``, ``tactile``).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        *,
        chunk: int = 32,
        history: int = 4,
        stride: int = 8,
        image_size: tuple[int, int] = (64, 64),
        cameras: Sequence[str] | None = None,
        split: str = "train",
        val_fraction: float = 0.1,
        fraction: float = 1.0,
        test_fraction: float = 0.0,
        normalizer: Mapping[NestedKey, object] | Callable[[TensorDictBase], TensorDictBase] | None = None,
        cache_dir: str | os.PathLike | None = None,
        seed: int = 0,
        skip_bad_episodes: bool = False,
        native: Mapping[str, object] | None = None,
    ) -> None:
        for name, v in (("chunk", chunk), ("history", history), ("stride", stride)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        self.root = os.fspath(root)
        self.chunk, self.history, self.stride = chunk, history, stride
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.split = split
        self.normalizer = normalizer
        dataset = open_dataset(root)
        if native is not None:  # a native dataset, mapped on the fly (ttp_rl.data.native)
            dataset = NativeView(dataset, **native)
        elif is_native(dataset):
            raise ValueError(
                f"{dataset.root}: a native LeRobot dataset (no {lf.STATE_MASK}, {lf.ACTION_MASK} "
                f"or {lf.TACTILE_AVAILABLE}): name its embodiment, native={{'embodiment': NAME}} "
                "(the recipes' data.embodiment=NAME), or import it with python -m "
                "ttp_rl.data.import_lerobot")
        self._cache_args = {
            "image_size": self.image_size,
            "cameras": list(cameras) if cameras is not None else None,
            "cache_dir": cache_dir,
            "skip_bad_episodes": skip_bad_episodes,
        }
        cache = open_frame_cache(dataset, **self._cache_args)
        self._cache_path = cache.path
        chosen = set(split_episodes(len(dataset), split=split, val_fraction=val_fraction,
                                    fraction=fraction, seed=seed,
                                    test_fraction=test_fraction))
        self.episodes = [i for i, ep in enumerate(cache.episode_index.tolist()) if ep in chosen]
        if not self.episodes:
            raise ValueError(f"{self.root}: split {split!r} has no (valid) episode")
        self._index(cache)

    def _index(self, cache: FrameCache) -> None:
        self._cache = cache
        self._data = cache.data
        pos = torch.tensor(self.episodes, dtype=torch.long)  # [E_split] cache episode positions
        lengths = cache.lengths[pos]
        self._pos = pos.repeat_interleave(lengths)  # [M] cache episode of each sample
        starts = cache.starts[self._pos]  # [M]
        offsets = torch.arange(len(self._pos)) - torch.repeat_interleave(
            torch.cumsum(lengths, 0) - lengths, lengths)  # [M] frame within the episode
        self._row = starts + offsets  # [M] flat cache row of frame t
        self._start = starts  # [M]
        self._end = starts + cache.lengths[self._pos]  # [M] exclusive
        self._emb = cache.embodiment_id  # [E]
        self._tasks = cache.tasks
        self._arange_k = torch.arange(self.chunk)  # [K]

    @property
    def embodiments(self) -> list[str]:
        return [self._cache.embodiments[i] for i in self.episodes]

    def __len__(self) -> int:
        return int(self._row.numel())

    def frame_values(self, key: NestedKey) -> tuple[torch.Tensor, torch.Tensor]:
        """Every frame of the split for a per-frame key (e.g. ``STATE_KEY``, ``ACTION_KEY``,
        ``STATE_MASK_KEY``): ``(values [M, ...], embodiment_id [M])`` -- what normalisers are
        fitted on. Raw values (the normaliser is not applied)."""
        return self._data.get(key)[self._row], self._emb[self._pos]

    def __getitem__(self, index: int) -> TensorDictBase:
        return self.__getitems__([index])[0]

    def __getitems__(self, indices: Sequence[int] | torch.Tensor) -> TensorDictBase:
        """A stacked ``[B]`` batch of the samples ``indices`` (one gather per key)."""
        idx = torch.as_tensor(indices, dtype=torch.long)  # [B]
        n = len(self)
        if idx.numel() and (int(idx.min()) < -n or int(idx.max()) >= n):
            raise IndexError(f"sample index out of range for {n} samples: {idx.tolist()!r}")
        idx = idx % n
        row, start, end = self._row[idx], self._start[idx], self._end[idx]  # [B]
        hist_rows, hist_pad = history_indices(row, length=self.history, stride=self.stride,
                                              episode_start=start)  # [B, L]
        chunk_rows = row.unsqueeze(-1) + self._arange_k  # [B, K]
        chunk_pad = chunk_rows >= end.unsqueeze(-1)  # [B, K]
        chunk_rows = torch.minimum(chunk_rows, (end - 1).unsqueeze(-1))  # pad = last frame
        d = self._data
        tactile = d.get(TACTILE_KEY)
        pos = self._pos[idx]  # [B]
        b = idx.shape[0]
        batch = TensorDict(
            {
                IMAGE_KEY: d.get(IMAGE_KEY)[row],  # [B, V, 3, H, W]
                STATE_KEY: d.get(STATE_KEY)[row],  # [B, 200]
                STATE_MASK_KEY: d.get(STATE_MASK_KEY)[row],
                TACTILE_KEY: tactile[row],  # [B, 2, 351]
                TACTILE_AVAILABLE_KEY: d.get(TACTILE_AVAILABLE_KEY)[row],  # [B, 2]
                TACTILE_HISTORY_KEY: tactile[hist_rows],  # [B, L, 2, 351]
                TACTILE_HISTORY_IS_PAD_KEY: hist_pad,
                ACTION_CHUNK_KEY: d.get(ACTION_KEY)[chunk_rows],  # [B, K, 200]
                ACTION_MASK_KEY: d.get(ACTION_MASK_KEY)[row],  # [B, 200]
                ACTION_IS_PAD_KEY: chunk_pad,
                TACTILE_CHUNK_KEY: tactile[chunk_rows],  # [B, K, 2, 351]
                EMBODIMENT_KEY: self._emb[pos],
                EPISODE_KEY: d.get(EPISODE_KEY)[row],
                FRAME_KEY: d.get(FRAME_KEY)[row],
            },
            batch_size=[b],
        )
        batch.set(INSTRUCTION_KEY, NonTensorStack.from_list([self._tasks[p] for p in pos.tolist()]))
        if isinstance(self.normalizer, Mapping):
            ids = batch.get(EMBODIMENT_KEY)
            for key, norm in self.normalizer.items():
                batch.set(key, norm.normalize(batch.get(key), ids))
        elif self.normalizer is not None:
            batch = self.normalizer(batch)
        if torch.utils.data.get_worker_info() is not None:
            batch = batch.consolidate()  # one storage: one shared-memory transfer per batch
        return batch

    # pickling (spawned DataLoader workers): re-open the memory map instead of copying it
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for k in ("_cache", "_data", "_pos", "_row", "_start", "_end", "_emb", "_tasks", "_arange_k"):
            state.pop(k, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._index(FrameCache.load(self._cache_path))


def collate_batch(batch: TensorDictBase | list[TensorDictBase]) -> TensorDictBase:
    """Pass a stacked batch through; stack a list of samples (for samplers yielding singles)."""
    if isinstance(batch, TensorDictBase):
        return batch
    return torch.stack(list(batch))


def make_dataloader(
    dataset: TactileChunkDataset,
    *,
    batch_size: int,
    num_workers: int = 0,
    shuffle: bool = True,
    seed: int = 0,
    drop_last: bool = False,
    prefetch_factor: int | None = None,
    persistent_workers: bool = False,
    multiprocessing_context: str | None = None,
) -> DataLoader:
    """A DataLoader of stacked ``[B]`` TensorDict batches (``__getitems__`` + :func:`collate_batch`).

    Shuffling is seeded (``seed``), so the batch order is reproducible. Workers re-open the
    memory-mapped cache (nothing large is pickled); ``multiprocessing_context="fork"`` starts
    them faster than the ``spawn`` default that importing torchrl sets.
    """
    gen = torch.Generator().manual_seed(seed)
    kwargs = {}
    if num_workers > 0:
        kwargs["persistent_workers"] = persistent_workers
        kwargs["multiprocessing_context"] = multiprocessing_context
        if prefetch_factor is not None:
            kwargs["prefetch_factor"] = prefetch_factor
    return DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=shuffle,
        num_workers=num_workers,
        drop_last=drop_last,
        collate_fn=collate_batch,
        generator=gen,
        **kwargs,
    )
