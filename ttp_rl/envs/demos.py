"""Collect demonstration episodes with TorchRL's ``Collector`` (e.g. from a scripted expert).

:func:`collect_episodes` runs a policy on a ``make_tactile_env`` env and returns each finished
episode as a TensorDict ``[T]`` of the frames a dataset stores (observation at t, the unified
action taken at t, the step's info). Writing them in the LeRobot format is the data package's
job (:class:`ttp_rl.data.writer.LeRobotWriter`; see ``scripts/collect_plugin_demos.py``), which
this floor does not import.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping

import torch
from tensordict import TensorDictBase

from ttp_rl import keys
from ttp_rl.progress import Progress

__all__ = ["collect_episodes"]

logger = logging.getLogger(__name__)

_FRAME_KEYS = (
    keys.STATE_KEY,
    keys.STATE_MASK_KEY,
    keys.TACTILE_KEY,
    keys.TACTILE_AVAILABLE_KEY,
    keys.TACTILE_NATIVE_KEY,
    keys.IMAGE_KEY,
    keys.ACTION_KEY,
)


def _split_episodes(batch: TensorDictBase, partial: dict) -> list[TensorDictBase]:
    """Cut a collected batch ``[T]`` at its done flags (``partial`` holds unfinished pieces)."""
    done = batch.get(("next", "done")).reshape(-1)
    traj = batch.get(("collector", "traj_ids")).reshape(-1)
    out = []
    for tid in torch.unique_consecutive(traj).tolist():
        piece = batch[traj == tid]
        partial.setdefault(tid, []).append(piece)
        if bool(done[traj == tid][-1]):
            out.append(torch.cat(partial.pop(tid), 0))
    return out


def collect_episodes(
    policy_factory: Callable[[], Callable],
    *,
    env_id: str = "TactilePlugIn-v1",
    episodes: int = 10,
    seed: int = 0,
    only_success: bool = True,
    max_attempts: int | None = None,
    env_kwargs: Mapping | None = None,
) -> list[TensorDictBase]:
    """Run a policy until ``episodes`` episodes (successful ones if ``only_success``) are in.

    Args:
        policy_factory: builds the policy (a TensorDict module writing the unified action).

    Keyword Args:
        env_id: the task.
        episodes: episodes to return.
        seed: the env's seed (fixed: the same call returns the same episodes).
        only_success: drop episodes whose last step is not a success.
        max_attempts: stop after this many episodes even if too few succeeded (default
            ``4 * episodes``); a warning says how many were kept.
        env_kwargs: keyword arguments of :func:`ttp_rl.envs.transforms.make_tactile_env`.

    Returns:
        Episodes as TensorDicts ``[T]`` with the observation keys of ``keys`` (at time t), the
        unified ``"action"`` ``[T, 200]``, ``("info", ...)`` of the step and ``"success"``-ful
        ends; ``language_instruction`` carries the task's instruction.
    """
    from torchrl.collectors import Collector

    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env(env_id, **dict(env_kwargs or {}))
    env.set_seed(seed)
    collector = Collector(
        env,
        policy_factory(),
        frames_per_batch=env.base_env.max_episode_steps,
        total_frames=-1,
        trust_policy=True,
    )
    max_attempts = 4 * episodes if max_attempts is None else max_attempts
    kept: list[TensorDictBase] = []
    seen, successes, partial = 0, 0, {}
    bar = Progress(f"collecting {env_id} episodes", total=episodes, unit="episode")
    try:
        for batch in collector:
            for ep in _split_episodes(batch, partial):
                seen += 1
                info = ep.get(("next", keys.ENV_INFO_KEY))
                ok = bool(info.get("success")[-1])
                successes += ok
                if ok or not only_success:
                    frames = ep.select(*[k for k in _FRAME_KEYS if k in ep.keys(True)])
                    frames.set(keys.ENV_INFO_KEY, info)
                    frames.set(keys.INSTRUCTION_KEY, ep.get(keys.INSTRUCTION_KEY))
                    kept.append(frames)
                    bar.update(1)
                bar.set_postfix(tried=seen, success_rate=f"{successes / seen:.2f}")
                if len(kept) >= episodes or seen >= max_attempts:
                    break
            if len(kept) >= episodes or seen >= max_attempts:
                break
    finally:
        bar.close()
        collector.shutdown()
        if not env.is_closed:
            env.close()
    if len(kept) < episodes:
        logger.warning(
            "collect_episodes: %d of %d episodes kept after %d", len(kept), episodes, seen
        )
    return kept
