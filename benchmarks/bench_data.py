"""Benchmark of the training-sample pipeline: cache open time and DataLoader throughput.

Writes a synthetic LeRobot dataset with ttp_rl's writer (one 64x64 ``ego`` camera, the tiny
config's image size), builds its frame cache once, then measures:

- ``first_open_s``: the first open (builds the frame cache when there is none);
- ``open_s``: opening the cached dataset (``TactileChunkDataset(...)``), median of 5;
- ``samples_per_s``: batches of 32 from :func:`make_dataloader` (pre-training windows:
  chunk 32, history 4, stride 8), after a warm-up.

The LAST line printed is a JSON object with those numbers (and the settings).

    python benchmarks/bench_data.py [--episodes 40] [--length 150] [--workers 0] [--batches 200]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from ttp_rl.train.precision import cpu_info


def write_synthetic(root: Path, *, episodes: int, length: int, size: int, seed: int = 0) -> None:
    from ttp_rl.data.lerobot_format import (
        ACTION,
        ACTION_MASK,
        STATE,
        STATE_MASK,
        TACTILE_AVAILABLE,
        TACTILE_LEFT,
        TACTILE_RIGHT,
        image_feature,
        tactile_features,
    )
    from ttp_rl.data.writer import LeRobotWriter

    rng = np.random.default_rng(seed)
    yy, xx = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    writer = LeRobotWriter(root, fps=30, features=tactile_features(cameras={"ego": (size, size)}),
                           embodiment="human_mano")
    for e in range(episodes):
        t = np.arange(length)[:, None, None]
        img = np.stack([(xx + 2 * t + e) % 256, (yy + t) % 256, np.broadcast_to((xx + yy) % 256, (length, size, size))], -1)
        mask = np.zeros((length, 200), bool)
        mask[:, 90:200] = True
        writer.add_episode({
            image_feature("ego"): img.astype(np.uint8),
            STATE: rng.standard_normal((length, 200)).astype(np.float32),
            STATE_MASK: mask,
            ACTION: rng.standard_normal((length, 200)).astype(np.float32),
            ACTION_MASK: mask,
            TACTILE_LEFT: rng.uniform(0, 1, (length, 351)).astype(np.float32),
            TACTILE_RIGHT: rng.uniform(0, 1, (length, 351)).astype(np.float32),
            TACTILE_AVAILABLE: np.ones((length, 2), bool),
        }, task=f"synthetic task {e % 5}")
    writer.finalize()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--length", type=int, default=150)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--batches", type=int, default=200)
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--root", type=Path, default=None, help="reuse/write the dataset here")
    args = parser.parse_args()

    import torch

    from ttp_rl.data.samples import TactileChunkDataset, make_dataloader

    torch.set_num_threads(1)
    tmp = tempfile.TemporaryDirectory()
    root = args.root or Path(tmp.name) / "ds"
    t0 = time.perf_counter()
    if not (root / "meta" / "info.json").exists():
        write_synthetic(root, episodes=args.episodes, length=args.length, size=args.size)
    write_s = time.perf_counter() - t0
    kw = dict(chunk=32, history=4, stride=8, image_size=(args.size, args.size), val_fraction=0.0)
    t0 = time.perf_counter()
    TactileChunkDataset(root, **kw)  # builds the cache if missing
    first_open_s = time.perf_counter() - t0  # includes the cache build when there is none
    opens = []
    for _ in range(5):
        t0 = time.perf_counter()
        ds = TactileChunkDataset(root, **kw)
        opens.append(time.perf_counter() - t0)
    loader = make_dataloader(ds, batch_size=args.batch_size, num_workers=args.workers, shuffle=True,
                             seed=0, drop_last=True, persistent_workers=args.workers > 0,
                             multiprocessing_context="fork" if args.workers else None)
    it = iter(loader)
    warm = 10
    n = 0
    while n < warm + args.batches:
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            continue
        if n == warm - 1:
            t0 = time.perf_counter()
        n += 1
    elapsed = time.perf_counter() - t0
    samples_per_s = args.batches * args.batch_size / elapsed
    print(f"frames={len(ds)} write_s={write_s:.1f} first_open_s={first_open_s:.1f} batch keys={len(batch.keys(True, True))}")
    print(json.dumps({
        "samples_per_s": round(samples_per_s, 1),
        "open_s": round(statistics.median(opens), 4),
        "first_open_s": round(first_open_s, 2),
        "frames": len(ds),
        "batch_size": args.batch_size,
        "image_size": [args.size, args.size],
        "views": 1,
        "chunk_history_stride": [32, 4, 8],
        "num_workers": args.workers,
        "machine": cpu_info(),
    }))


if __name__ == "__main__":
    main()
