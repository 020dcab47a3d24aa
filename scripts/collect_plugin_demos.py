"""Collect TactilePlugIn-v1 demonstrations from the scripted touch expert as a LeRobot dataset.

    python scripts/collect_plugin_demos.py --out outputs/plugin_demos --episodes 20
    python scripts/collect_plugin_demos.py --out /tmp/d --episodes 2 --no-camera

Episodes come from :func:`ttp_rl.envs.demos.collect_episodes` (TorchRL ``Collector``, the
expert in ``ttp_rl.envs.experts.plug_in``, fixed seed, successful episodes only) and are written
by :class:`ttp_rl.data.writer.LeRobotWriter` with ttp_rl's standard features (unified state and
action, their masks, unified touch per hand, the base camera as a video unless ``--no-camera``).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from ttp_rl import keys


def episode_frames(ep, *, camera: str | None) -> dict[str, np.ndarray]:
    """One collected episode ``[T]`` -> the writer's feature name -> ``[T, ...]`` arrays."""
    from ttp_rl.data import lerobot_format as lf

    tactile = ep.get(keys.TACTILE_KEY).numpy()  # [T, hands, 351]
    available = ep.get(keys.TACTILE_AVAILABLE_KEY).numpy()  # [T, hands]
    mask = ep.get(keys.STATE_MASK_KEY).numpy()
    frames = {
        lf.STATE: ep.get(keys.STATE_KEY).numpy(),
        lf.STATE_MASK: mask,
        lf.ACTION: ep.get(keys.ACTION_KEY).numpy(),
        lf.ACTION_MASK: mask,
        lf.TACTILE_AVAILABLE: available,
    }
    for i, hand in enumerate(keys.HAND_NAMES):
        frames[lf.TACTILE_BY_HAND[hand]] = tactile[:, i]
    if camera is not None:
        img = ep.get(keys.IMAGE_KEY)[:, 0]  # [T, 3, H, W], the first view
        frames[lf.image_feature(camera)] = img.permute(0, 2, 3, 1).contiguous().numpy()
    return frames


def main(argv: list[str] | None = None) -> Path:
    from ttp_rl.data.lerobot_format import tactile_features
    from ttp_rl.data.writer import LeRobotWriter
    from ttp_rl.envs.demos import collect_episodes
    from ttp_rl.envs.experts.plug_in import PlugInExpert

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to create")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env-id", default="TactilePlugIn-v1")
    parser.add_argument("--no-camera", action="store_true", help="state-only dataset")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    camera = None if args.no_camera else "base_camera"
    eps = collect_episodes(
        lambda: PlugInExpert(seed=args.seed),
        env_id=args.env_id,
        episodes=args.episodes,
        seed=args.seed,
        env_kwargs={"obs_mode": "state" if camera is None else "rgb", "history_length": 0},
    )
    cams = {} if camera is None else {camera: tuple(eps[0].get(keys.IMAGE_KEY).shape[-2:])}
    env_fps = 20  # the tasks' control frequency
    writer = LeRobotWriter(
        args.out,
        fps=env_fps,
        features=tactile_features(cameras=cams),
        embodiment="franka_gripper",
        overwrite=args.overwrite,
    )
    for ep in eps:
        task = ep.get_non_tensor(keys.INSTRUCTION_KEY)
        task = task[0] if isinstance(task, list) else task
        writer.add_episode(episode_frames(ep, camera=camera), task=str(task))
    root = writer.finalize()
    print(f"wrote {len(eps)} episodes to {root}")
    return root


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    main()
