"""Record one episode of a task as a rerun ``.rrd`` file: the camera, the unified touch on the
hand meshes, the state and action, the task's metrics and its success.

    python -m ttp_rl.envs.record SoftHard --out softhard.rrd              # the scripted expert
    python -m ttp_rl.envs.record PickPlaceChips --policy expert_blind --seed 3 --out blind.rrd
    rerun softhard.rrd

The episode is the first one of ``python -m ttp_rl.envs.evaluate TASK --seed SEED`` on the split
(the same scene and draws), run by the task's scripted expert (``expert``), the same expert with its touch zeroed
(``expert_blind``; the recording then shows the touch it was denied: the readings are zeroed
only on the policy's side) or uniform random actions. Prints one JSON object last: the file,
the steps, the success and the task's metrics at the episode's end.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import torch

__all__ = ["record_episode"]

logger = logging.getLogger(__name__)


class _PolicyView:
    """Runs ``policy`` on a copy of the tensordict (so the blind expert's zeroing stays on its
    side) and writes only its action back."""

    def __init__(self, policy) -> None:
        self.policy = policy

    def __call__(self, td):
        from ttp_rl import keys

        out = self.policy(td.clone())
        td.set(keys.ACTION_KEY, out.get(keys.ACTION_KEY))
        return td


def record_episode(task: str, out: str | Path, *, policy: str = "expert", seed: int = 0,
                   split: str = "id", camera_size: int = 128, max_steps: int | None = None,
                   reconfigure: bool = True) -> dict:
    """Run one episode and write it to ``out`` (a ``.rrd`` file).

    Args:
        task: a task name or env id.
        out: the recording's path.

    Keyword Args:
        policy: ``"expert"``, ``"expert_blind"`` or ``"random"``.
        seed: the episode's seed.
        split: ``"id"`` or ``"ood"``.
        camera_size: the camera's width and height (px).
        max_steps: the episode's length (default: the task's registered one).
        reconfigure: rebuild the scene at the reset (as evaluation does).

    Returns:
        ``{"file", "task", "env_id", "policy", "seed", "steps", "success", "metrics"}``.
    """
    from ttp_rl import keys
    from ttp_rl.envs.evaluate import POLICIES, TouchZeroed
    from ttp_rl.envs.tasks import get_task
    from ttp_rl.envs.transforms import make_tactile_env
    from ttp_rl.viz import log_rollout

    spec = get_task(task)
    if split not in spec.splits:
        raise ValueError(f"{spec.name}: no split {split!r}; it has {list(spec.splits)}")
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    env_id = spec.splits[split]
    camera = {"sensor_configs": {"width": int(camera_size), "height": int(camera_size)}}
    env = make_tactile_env(env_id, history_length=0, obs_mode="rgb", env_kwargs=camera,
                           reconfigure_on_reset=bool(reconfigure),
                           **({} if max_steps is None else {"max_episode_steps": max_steps}))
    try:
        if policy == "random":
            actor = None
        else:
            expert = spec.make_expert(seed=seed, embodiment=spec.embodiment)
            actor = _PolicyView(TouchZeroed(expert) if policy == "expert_blind" else expert)
        env.set_seed(seed)
        horizon = env.base_env.max_episode_steps
        rollout = env.rollout(horizon, policy=actor, break_when_any_done=True)  # [T]
    finally:
        env.close()
    info = rollout.get(("next", keys.ENV_INFO_KEY))
    metrics = {k: info.get(k).float() for k in spec.metrics if k in info.keys()}
    success = info.get("success").reshape(-1)
    path = log_rollout(Path(out), rollout=rollout, metrics=metrics, success=success,
                       instruction=spec.instruction, embodiment=spec.embodiment)
    summary = {"file": str(path), "task": spec.name, "env_id": env_id, "policy": policy,
               "seed": int(seed), "steps": int(rollout.shape[0]),
               "success": bool(success[-1]),
               "metrics": {k: float(v.reshape(-1)[-1]) for k, v in metrics.items()}}
    logger.info("recorded %s (%s, %d steps) to %s", env_id, policy, summary["steps"], path)
    return summary


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("task", help="task name or env id (e.g. SoftHard, PickPlaceChips-v1)")
    parser.add_argument("--out", required=True, help="the .rrd file to write")
    parser.add_argument("--policy", default="expert", help="expert, expert_blind or random")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--split", choices=("id", "ood"), default="id")
    parser.add_argument("--camera-size", type=int, default=128)
    parser.add_argument("--max-steps", type=int, default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    torch.set_num_threads(1)
    summary = record_episode(args.task, args.out, policy=args.policy, seed=args.seed,
                             split=args.split, camera_size=args.camera_size,
                             max_steps=args.max_steps)
    sys.stdout.write(json.dumps(summary) + "\n")
    return summary


if __name__ == "__main__":
    main()
