"""A memory-mapped cache of a dataset's decoded frames and per-frame tensors, for fast sampling.

The cache holds, for the whole dataset, flat ``[N]`` arrays (one row per frame, episodes back to
back) in a memory-mapped :class:`~tensordict.TensorDict` whose leaves are keyed by
:mod:`ttp_rl.keys` constants:

==========================  ===========================  ========================================
key                         dtype / shape                content
==========================  ===========================  ========================================
``IMAGE_KEY``               uint8 ``[N, V, 3, H, W]``    video frames resized to ``image_size``
``STATE_KEY``               float32 ``[N, 200]``         unified state
``STATE_MASK_KEY``          bool ``[N, 200]``
``ACTION_KEY``              float32 ``[N, 200]``         unified action a_t
``ACTION_MASK_KEY``         bool ``[N, 200]``
``TACTILE_KEY``             float32 ``[N, 2, 351]``      (left, right)
``TACTILE_AVAILABLE_KEY``   bool ``[N, 2]``
``EPISODE_KEY``             int64 ``[N]``                the dataset's episode index
``FRAME_KEY``               int64 ``[N]``                frame index within the episode
==========================  ===========================  ========================================

plus ``episodes.json`` (per cached episode: flat start, length, dataset index, task, embodiment
name and id). Opening a cache maps files and reads that small JSON: its cost does not grow with
the dataset's size. The cache folder name is a hash of the dataset's content (info.json, and the
size and mtime of every metadata/data/video file), the image size, the cameras and the cache
format, so an edited dataset gets a fresh cache; it is built in a temp folder and renamed into
place (atomic: a killed build leaves no cache that reads wrong).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.reader import TactileDataset
from ttp_rl.data.staging import staging_dir
from ttp_rl.keys import (
    ACTION_DIM,
    ACTION_KEY,
    ACTION_MASK_KEY,
    EPISODE_KEY,
    FRAME_KEY,
    HAND_NAMES,
    IMAGE_KEY,
    NUM_HANDS,
    NUM_TAXELS,
    STATE_KEY,
    STATE_MASK_KEY,
    TACTILE_AVAILABLE_KEY,
    TACTILE_KEY,
)
from ttp_rl.progress import Progress

__all__ = ["FrameCache", "content_key", "open_frame_cache", "resize_frames"]

log = logging.getLogger(__name__)

CACHE_FORMAT_VERSION = 1
_EPISODES_FILE = "episodes.json"


def content_key(dataset: TactileDataset, *, image_size: tuple[int, int], cameras: list[str]) -> str:
    """Hash of the dataset's content and the cache's parameters (names the cache folder)."""
    h = hashlib.sha256()
    h.update((dataset.root / lf.INFO_PATH).read_bytes())
    for sub in ("meta", "data", "videos"):
        base = dataset.root / sub
        for path in sorted(base.rglob("*")) if base.exists() else ():
            if path.is_file():
                st = path.stat()
                h.update(f"{path.relative_to(dataset.root)}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    # a native dataset's view adds its mapping (ttp_rl.data.native)
    tag = getattr(dataset, "cache_tag", None)
    h.update(json.dumps([CACHE_FORMAT_VERSION, list(image_size), cameras, *([tag] if tag else [])])
             .encode())
    return h.hexdigest()[:24]


def resize_frames(frames: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """uint8 ``[T, H, W, 3]`` -> uint8 ``[T, 3, h, w]`` (antialiased bilinear when the size changes)."""
    x = frames.permute(0, 3, 1, 2)  # [T, 3, H, W]
    if tuple(x.shape[-2:]) == tuple(size):
        return x.contiguous()
    y = F.interpolate(x.float(), size=tuple(size), mode="bilinear", antialias=True, align_corners=False)
    return y.round_().clamp_(0, 255).to(torch.uint8)  # [T, 3, h, w]


@dataclass
class FrameCache:
    """An opened cache.

    Attributes:
        path: the cache folder.
        data: flat memory-mapped TensorDict ``[N]`` (see the module docstring); leaves are plain
            tensors backed by the mapped files.
        starts, lengths, episode_index, embodiment_id: long ``[E]`` per cached episode (flat start
            row, number of frames, the dataset's episode index, registry id).
        tasks, embodiments: per cached episode, the instruction and embodiment name.
        skipped: dataset episodes left out (``skip_bad_episodes=True``) with the reason.
        cameras: video features, in the order of the image ``V`` axis.
    """

    path: Path
    data: TensorDictBase
    starts: torch.Tensor
    lengths: torch.Tensor
    episode_index: torch.Tensor
    embodiment_id: torch.Tensor
    tasks: list[str]
    embodiments: list[str]
    skipped: dict[int, str]
    cameras: list[str]

    @classmethod
    def load(cls, path: Path) -> FrameCache:
        meta = json.loads((path / _EPISODES_FILE).read_text())
        td = TensorDict.load_memmap(path / "frames")
        data = td.apply(lambda t: t.as_subclass(torch.Tensor))  # plain tensors over the mmap
        eps = meta["episodes"]
        return cls(
            path=path,
            data=data,
            starts=torch.tensor([e["start"] for e in eps], dtype=torch.long),
            lengths=torch.tensor([e["length"] for e in eps], dtype=torch.long),
            episode_index=torch.tensor([e["episode_index"] for e in eps], dtype=torch.long),
            embodiment_id=torch.tensor([e["embodiment_id"] for e in eps], dtype=torch.long),
            tasks=[e["task"] for e in eps],
            embodiments=[e["embodiment"] for e in eps],
            skipped={int(k): v for k, v in meta["skipped"].items()},
            cameras=list(meta["cameras"]),
        )


def open_frame_cache(
    dataset: TactileDataset,
    *,
    image_size: tuple[int, int],
    cameras: list[str] | None = None,
    cache_dir: str | os.PathLike | None = None,
    skip_bad_episodes: bool = False,
) -> FrameCache:
    """Open the dataset's cache, building it first if it is missing or stale.

    Args:
        dataset: the opened dataset.

    Keyword Args:
        image_size: ``(H, W)`` the frames are resized to.
        cameras: video features, in ``V`` order (default: all, in info.json order).
        cache_dir: folder holding caches (default ``<dataset root>/.ttp_rl_cache``).
        skip_bad_episodes: leave out (and log) episodes whose data is corrupt or whose
            embodiment is unknown, instead of raising.

    Raises:
        ValueError: corrupt data (naming file, episode, frame and key), an unknown embodiment,
            an unknown camera.
    """
    cameras = list(dataset.video_keys) if cameras is None else list(cameras)
    for cam in cameras:
        if cam not in dataset.video_keys:
            raise ValueError(f"{dataset.root / lf.INFO_PATH}: camera {cam!r} is not a video feature; have {dataset.video_keys}")
    if not cameras:
        raise ValueError(f"{dataset.root / lf.INFO_PATH}: the dataset has no video feature (training samples need images)")
    base = Path(cache_dir) if cache_dir is not None else dataset.root / ".ttp_rl_cache"
    path = base / content_key(dataset, image_size=tuple(image_size), cameras=cameras)
    if not (path / _EPISODES_FILE).exists():
        _build(dataset, path, image_size=tuple(image_size), cameras=cameras, skip_bad_episodes=skip_bad_episodes)
    cache = FrameCache.load(path)
    if cache.skipped and not skip_bad_episodes:  # built earlier with skip_bad_episodes=True
        first = next(iter(cache.skipped.values()))
        raise ValueError(
            f"{dataset.root}: {len(cache.skipped)} corrupt episode(s) {sorted(cache.skipped)} "
            f"(pass skip_bad_episodes=True to leave them out); the first: {first}"
        )
    for ep, reason in cache.skipped.items():
        log.warning("skipping episode %d: %s", ep, reason)
    return cache


def _episode_rows(dataset: TactileDataset, ep: int, cameras: list[str], size: tuple[int, int]) -> dict:
    """Read, check and convert one episode into cache rows (raises ValueError on bad data).

    Every numeric column of the episode is read and checked (:meth:`TactileDataset.numpy_columns`,
    bookkeeping included), not only those the samples use: a dataset that is corrupt anywhere is
    not trained on."""
    from ttp_rl.spaces.embodiments import embodiment_id

    name = dataset.embodiment(ep)  # checked against the registry
    need = [lf.STATE, lf.STATE_MASK, lf.ACTION, lf.ACTION_MASK, *lf.TACTILE_BY_HAND.values(), lf.TACTILE_AVAILABLE]
    missing = [k for k in need if k not in dataset.features]
    if missing:
        raise lf.DatasetError(lf.Problem(str(dataset.root / lf.INFO_PATH), f"features {missing} are missing "
                                         "(ttp_rl's training samples need them)", key=missing[0]))
    cols = dataset.numpy_columns(ep)
    tactile = np.stack([cols[lf.TACTILE_BY_HAND[h]] for h in HAND_NAMES], axis=1)  # [T, 2, 351]
    images = torch.stack([resize_frames(dataset.frames(ep, c), size) for c in cameras], dim=1)  # [T, V, 3, h, w]
    return {
        "rows": {
            IMAGE_KEY: images,
            STATE_KEY: torch.from_numpy(cols[lf.STATE].astype(np.float32)),
            STATE_MASK_KEY: torch.from_numpy(cols[lf.STATE_MASK].astype(bool)),
            ACTION_KEY: torch.from_numpy(cols[lf.ACTION].astype(np.float32)),
            ACTION_MASK_KEY: torch.from_numpy(cols[lf.ACTION_MASK].astype(bool)),
            TACTILE_KEY: torch.from_numpy(tactile.astype(np.float32)),
            TACTILE_AVAILABLE_KEY: torch.from_numpy(cols[lf.TACTILE_AVAILABLE].astype(bool)),
            EPISODE_KEY: torch.full((dataset.episodes[ep].length,), ep, dtype=torch.long),
            FRAME_KEY: torch.from_numpy(cols[lf.FRAME_INDEX].astype(np.int64)),
        },
        "task": dataset.task(ep),
        "embodiment": name,
        "embodiment_id": embodiment_id(name),
    }


def _build(dataset: TactileDataset, path: Path, *, image_size, cameras, skip_bad_episodes) -> None:
    # the arrays are sized by the metadata's lengths: check them against the data files first
    # (a lying length, e.g. a huge one, is refused here, not allocated)
    wrong = {p.episode: p for p in dataset.row_count_problems()}
    if wrong and not skip_bad_episodes:  # an unreadable file is one problem, not one per episode
        first: dict[tuple[str, str], lf.Problem] = {}
        for p in wrong.values():
            first.setdefault((p.file, p.message), p)
        raise lf.DatasetError(list(first.values()))
    n = sum(e.length for e in dataset.episodes if e.index not in wrong)
    h, w = image_size
    tmp = staging_dir(path)  # renamed into place once complete
    td = TensorDict(batch_size=[n]).memmap_(tmp / "frames")
    specs = {
        IMAGE_KEY: ((n, len(cameras), 3, h, w), torch.uint8),
        STATE_KEY: ((n, ACTION_DIM), torch.float32),
        STATE_MASK_KEY: ((n, ACTION_DIM), torch.bool),
        ACTION_KEY: ((n, ACTION_DIM), torch.float32),
        ACTION_MASK_KEY: ((n, ACTION_DIM), torch.bool),
        TACTILE_KEY: ((n, NUM_HANDS, NUM_TAXELS), torch.float32),
        TACTILE_AVAILABLE_KEY: ((n, NUM_HANDS), torch.bool),
        EPISODE_KEY: ((n,), torch.long),
        FRAME_KEY: ((n,), torch.long),
    }
    arrays = {k: td.make_memmap(k, shape=list(s), dtype=d) for k, (s, d) in specs.items()}
    episodes, skipped = [], {}
    start = 0
    log.info("building the frame cache of %s (%d episodes, %d frames) in %s", dataset.root, len(dataset), n, path)
    with Progress("building the frame cache", total=len(dataset), unit="episode") as bar:
        for ep in range(len(dataset)):
            length = dataset.episodes[ep].length
            if ep in wrong:  # no rows allocated for it
                log.warning("skipping episode %d: %s", ep, wrong[ep])
                skipped[ep] = str(wrong[ep])
                bar.update(1)
                continue
            try:
                out = _episode_rows(dataset, ep, cameras, image_size)
            except ValueError as err:
                if not skip_bad_episodes:
                    shutil.rmtree(tmp, ignore_errors=True)
                    raise
                log.warning("skipping episode %d: %s", ep, err)
                skipped[ep] = str(err)
                start += length  # its rows stay unused
                bar.update(1)
                continue
            for key, value in out["rows"].items():
                arrays[key][start : start + length] = value
            episodes.append({"start": start, "length": length, "episode_index": ep, "task": out["task"],
                             "embodiment": out["embodiment"], "embodiment_id": out["embodiment_id"]})
            start += length
            bar.update(1)
    if not episodes:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ValueError(f"{dataset.root}: every episode is corrupt; nothing to cache")
    for value in arrays.values():
        value.flush() if hasattr(value, "flush") else None
    (tmp / _EPISODES_FILE).write_text(json.dumps({
        "format": CACHE_FORMAT_VERSION, "dataset": str(dataset.root), "image_size": list(image_size),
        "cameras": cameras, "episodes": episodes, "skipped": {str(k): v for k, v in skipped.items()},
    }))
    try:
        os.replace(tmp, path)
    except OSError:  # another process built the same cache meanwhile
        if not (path / _EPISODES_FILE).exists():
            raise
        shutil.rmtree(tmp, ignore_errors=True)
