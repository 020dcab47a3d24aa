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

from ttp_rl import keys


def main(argv: list[str] | None = None) -> Path:
    from ttp_rl.data.lerobot_format import tactile_features
    from ttp_rl.data.writer import LeRobotWriter
    from ttp_rl.envs.demo_cache import episode_frames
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
        writer.add_episode(episode_frames(ep, tuple(cams)), task=str(task))
    root = writer.finalize()
    print(f"wrote {len(eps)} episodes to {root}")
    return root


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    main()
