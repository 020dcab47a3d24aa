"""Show a dataset episode in rerun: ``python -m ttp_rl.viz.dataset DIR --episode N --out FILE.rrd``.

Every frame of the episode on the ``step`` timeline: its camera frames, the measured touch on
both hands (posed by the hand model from the unified state for ``human_mano`` data, else the
rest-hand display; a hand without a sensor is grey), the action as slot scalars, the next
``chunk`` actions as the target trajectory, and the instruction.

``--spawn`` opens a viewer instead of writing a file (needs a display).

:mod:`ttp_rl.data` sits on the same floor as :mod:`ttp_rl.viz`, so it is imported inside the
functions here, never at import time (``ttp_rl.viz`` does not depend on ``ttp_rl.data``).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ttp_rl.keys import HAND_NAMES
from ttp_rl.viz.rerun_log import RerunLogger

__all__ = ["log_dataset_episode", "main"]

if TYPE_CHECKING:
    from ttp_rl.data.reader import TactileDataset

log = logging.getLogger(__name__)


def log_dataset_episode(
    target: RerunLogger | str | os.PathLike,
    dataset: TactileDataset | str | os.PathLike,
    episode: int,
    *,
    chunk: int = 10,
    max_frames: int | None = None,
    first_step: int = 0,
    **logger_kwargs: object,
) -> Path | None:
    """Log one episode of a LeRobot tactile dataset.

    Args:
        target: a :class:`RerunLogger`, or a path for a new ``.rrd`` file.
        dataset: an opened dataset or its folder.
        episode: episode index.

    Keyword Args:
        chunk: length of the future-action trajectory drawn per frame (0: none); it is cut at
            the episode end.
        max_frames: log only the first frames.
        first_step: timeline value of frame 0.
        **logger_kwargs: :class:`RerunLogger` options when ``target`` is a path.

    Returns:
        The ``.rrd`` path when ``target`` was a path, else None.
    """
    from ttp_rl.data import lerobot_format as lf
    from ttp_rl.data.reader import TactileDataset, open_dataset

    ds = dataset if isinstance(dataset, TactileDataset) else open_dataset(dataset)
    if not 0 <= episode < ds.num_episodes:
        raise IndexError(f"{str(ds.root)!r}: episode {episode!r} out of range [0, {ds.num_episodes})")
    if chunk < 0:
        raise ValueError(f"chunk must be >= 0, got {chunk!r}")
    cols = ds.numpy_columns(episode)
    length = ds.episodes[episode].length
    frames = length if max_frames is None else min(length, int(max_frames))
    cams = {lf.camera_of(k): ds.frames_numpy(episode, k) for k in ds.video_keys}  # [T, H, W, 3]
    tactile = None
    if all(lf.TACTILE_BY_HAND[h] in cols for h in HAND_NAMES):
        tactile = np.stack([cols[lf.TACTILE_BY_HAND[h]] for h in HAND_NAMES], 1)  # [T, hands, 351]
    available = cols.get(lf.TACTILE_AVAILABLE)
    state, action = cols.get(lf.STATE), cols.get(lf.ACTION)
    mask, state_mask = cols.get(lf.ACTION_MASK), cols.get(lf.STATE_MASK)
    embodiment = ds.embodiment(episode)
    instruction = ds.task(episode)

    if isinstance(target, RerunLogger):
        if logger_kwargs:
            raise ValueError(f"logger options {sorted(logger_kwargs)} apply only when a path is given")
        logger, owned = target, False
    else:
        logger, owned = RerunLogger(path=target, **logger_kwargs), True
    try:
        for t in range(frames):
            logger.log_step(
                first_step + t,
                images={c: v[t] for c, v in cams.items()} or None,
                tactile=None if tactile is None else tactile[t],
                tactile_available=None if available is None else available[t],
                state=None if state is None else state[t],
                state_mask=None if state_mask is None else state_mask[t],
                action=None if action is None else action[t],
                action_mask=None if mask is None else mask[t],
                target_action_chunk=None if action is None or chunk == 0 else action[t : t + chunk],
                metrics={"frame": t},
                instruction=instruction,
                embodiment=embodiment,
            )
    finally:
        if owned:
            logger.close()
    log.info("logged episode %d of %s (%d frames)", episode, ds.root, frames)
    return logger.path if owned else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Show a ttp_rl dataset episode in rerun.")
    parser.add_argument("dataset", help="dataset folder (LeRobot v3.0 or v2.1)")
    parser.add_argument("--episode", type=int, default=0)
    out = parser.add_mutually_exclusive_group(required=True)
    out.add_argument("--out", help="write this .rrd file")
    out.add_argument("--spawn", action="store_true", help="open a rerun viewer")
    parser.add_argument("--chunk", type=int, default=10, help="future actions drawn per frame")
    parser.add_argument("--max-frames", type=int, default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.out:
        path = log_dataset_episode(args.out, args.dataset, args.episode, chunk=args.chunk,
                                   max_frames=args.max_frames)
        log.info("wrote %s (%d bytes)", path, path.stat().st_size)
    else:
        with RerunLogger(spawn=True) as logger:
            log_dataset_episode(logger, args.dataset, args.episode, chunk=args.chunk,
                                max_frames=args.max_frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
