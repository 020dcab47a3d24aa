"""Evaluate a policy on a task's ID / OOD splits with TorchRL's ``Collector``.

For each split: a fresh env (``make_tactile_env``), seeded once with the split's fixed seed, a
``Collector`` run until ``episodes`` episodes have ended, and per-episode results read from the
last step of each trajectory (``("next", "info", ...)``). Summaries: success rate with a 95%
Wilson interval, task metrics with 95% Student-t intervals; optionally written as JSON.

Examples:
    >>> from ttp_rl.envs.experts.plug_in import PlugInExpert
    >>> report = evaluate_policy(lambda: PlugInExpert(seed=0), episodes=10,
    ...                          out_path="outputs/eval_expert.json")  # doctest: +SKIP
    >>> report["splits"]["id"]["success_rate"]  # doctest: +SKIP
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import torch
from tensordict import TensorDictBase

from ttp_rl import keys

__all__ = ["PLUG_IN_SPLITS", "wilson_interval", "mean_interval", "evaluate_policy"]

logger = logging.getLogger(__name__)

#: split name -> env id, for the PlugIn task.
PLUG_IN_SPLITS: dict[str, str] = {"id": "TactilePlugIn-v1", "ood": "TactilePlugInOOD-v1"}
_DEFAULT_METRICS = ("obj_to_goal_dist", "obj_to_goal_angle", "insertion_depth")


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> dict[str, float]:
    """Success rate and its Wilson score interval (95% for the default ``z``)."""
    if n <= 0:
        raise ValueError(f"need at least one episode, got n={n!r}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return {"mean": p, "low": max(0.0, centre - half), "high": min(1.0, centre + half), "n": n}


def mean_interval(values: Sequence[float]) -> dict[str, float]:
    """Mean and its 95% Student-t interval (``low == high == mean`` for one value)."""
    n = len(values)
    if n == 0:
        raise ValueError("mean_interval needs at least one value")
    mean = sum(values) / n
    if n == 1:
        return {"mean": mean, "low": mean, "high": mean, "n": 1}
    from scipy.stats import t

    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    half = float(t.ppf(0.975, n - 1)) * math.sqrt(var / n)
    return {"mean": mean, "low": mean - half, "high": mean + half, "n": n}


def _episodes_from_batch(batch, metrics: Sequence[str], lengths: dict[int, int]) -> list[dict]:
    """Per finished trajectory of a collected batch ``[T]``: success, length and metrics
    (``lengths`` carries the steps of trajectories that span batches)."""
    done = batch.get(("next", "done")).reshape(-1)
    traj = batch.get(("collector", "traj_ids")).reshape(-1)
    info = batch.get(("next", keys.ENV_INFO_KEY))
    out = []
    for tid in traj.tolist():
        lengths[tid] = lengths.get(tid, 0) + 1
    for t in torch.nonzero(done).reshape(-1).tolist():
        tid = int(traj[t])
        steps = lengths.pop(tid)
        row = {
            "traj_id": tid,
            "steps": steps,
            "success": bool(info.get("success")[t]),
            "physics_unstable": bool(info.get("physics_unstable")[t]),
            "action_clip_count": int(info.get("action_clip_count")[t]),
        }
        for name in metrics:
            if name in info.keys():
                row[name] = float(info.get(name)[t])
        out.append(row)
    return out


def evaluate_policy(
    policy_factory: Callable[[], Callable],
    *,
    splits: Mapping[str, str] = PLUG_IN_SPLITS,
    episodes: int = 10,
    seed: int = 0,
    metrics: Sequence[str] = _DEFAULT_METRICS,
    env_kwargs: Mapping | None = None,
    out_path: str | Path | None = None,
    on_batch: Callable[[str, TensorDictBase], None] | None = None,
) -> dict:
    """Run ``episodes`` episodes of a policy on each split and summarise them.

    Args:
        policy_factory: builds a fresh policy per split (a TensorDict module reading the env's
            keys and writing the unified ``"action"``).

    Keyword Args:
        splits: split name -> env id.
        episodes: episodes per split.
        seed: the fixed seed of every split's env (episode ``i`` of a split starts from the same
            state for every policy; with ``env_kwargs={"reconfigure_on_reset": True}`` it also
            carries no float-level physics state from the policy's earlier episodes).
        metrics: info entries summarised (read at each episode's last step).
        env_kwargs: keyword arguments of :func:`ttp_rl.envs.transforms.make_tactile_env`.
        out_path: write the report there as JSON.
        on_batch: called as ``on_batch(split, batch)`` with every collected rollout batch
            ``[T]`` (e.g. to log it with :func:`ttp_rl.viz.log_rollout`).

    Returns:
        ``{"seed", "episodes", "splits": {name: {"env_id", "success_rate", "metrics",
        "per_episode"}}}``.
    """
    from torchrl.collectors import Collector

    from ttp_rl.envs.transforms import make_tactile_env

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    report: dict = {"seed": seed, "episodes": episodes, "splits": {}}
    for split, env_id in splits.items():
        env = make_tactile_env(env_id, **dict(env_kwargs or {}))
        env.set_seed(seed)
        horizon = env.base_env.max_episode_steps
        collector = Collector(
            env,
            policy_factory(),
            frames_per_batch=horizon,
            total_frames=-1,
            reset_at_each_iter=False,
            trust_policy=True,
        )
        results: list[dict] = []
        lengths: dict[int, int] = {}
        try:
            for batch in collector:
                if on_batch is not None:
                    on_batch(split, batch)
                results.extend(_episodes_from_batch(batch, metrics, lengths))
                if len(results) >= episodes:
                    break
        finally:
            collector.shutdown()
            if not env.is_closed:
                env.close()
        results = results[:episodes]
        summary = {
            "env_id": env_id,
            "success_rate": wilson_interval(sum(r["success"] for r in results), len(results)),
            "metrics": {
                name: mean_interval([r[name] for r in results])
                for name in metrics
                if all(name in r for r in results)
            },
            "per_episode": results,
        }
        logger.info("%s (%s): success %.2f", split, env_id, summary["success_rate"]["mean"])
        report["splits"][split] = summary
    if out_path is not None:
        path = Path(out_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=2) + "\n")
    return report
