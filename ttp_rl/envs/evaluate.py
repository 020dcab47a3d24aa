"""Evaluate a policy on a task's ID / OOD splits with TorchRL's ``Collector``.

One command for every registered task (:mod:`ttp_rl.envs.tasks`)::

    python -m ttp_rl.envs.evaluate SoftHard-v1 --policy expert --episodes 50 --seed 0
    python -m ttp_rl.envs.evaluate SoftHard --policy expert_blind --split ood

    python -m ttp_rl.envs.evaluate SoftHard --policy outputs/posttrain/SoftHard/<run> --episodes 50

``--policy``: ``expert`` (the task's scripted expert), ``expert_blind`` (the same expert with its
touch zeroed, :class:`TouchZeroed`; proprioception kept), ``random`` (uniform controller
actions), or a post-trained TTP checkpoint: a ``recipes/posttrain.py`` run directory, its
``checkpoints/`` folder, one ``step_<N>`` folder or a file in it
(:func:`ttp_rl.envs.checkpoint_policy.load_checkpoint_policy`: weights, model config,
normalisers and the env actor's settings, all read from the checkpoint). A checkpoint's policy
runs as post-training evaluated it: the env built with the checkpoint's
:func:`~ttp_rl.envs.transforms.make_tactile_env` keyword arguments (history length / stride,
RGB at the model's image size, ``image_every`` = the replan interval, its episode length and task
keyword arguments), its input tactile-masked if it is the blind variant, bf16 autocast where the
CPU does bf16 natively (:func:`ttp_rl.train.precision.resolve_precision`), and the torch RNG of
its flow sampling seeded with ``--seed`` at the start of every split (same checkpoint and seed:
same report). A checkpoint of another task or embodiment is refused, naming both. The last line
printed is one JSON object: ``task``, ``policy`` (the name, or the path as given), ``episodes``,
``seed`` (a checkpoint's also ``checkpoint``: the folder read, its step, tactile, replan
interval) and per split the success rate with its 95% Wilson interval and the task's metrics
with 95% Student-t intervals.

For each split: a fresh env (``make_tactile_env``; its scene rebuilt at every reset, so that an
episode depends on its seed alone, unless ``--no-reconfigure``), seeded once with the split's
fixed seed, a ``Collector`` run until ``episodes`` episodes have ended, and per-episode results
(with each episode's seed) read from the last step of each trajectory (``("next", "info",
...)``). Summaries: success rate with a 95%
Wilson interval, task metrics with 95% Student-t intervals; optionally written as JSON.

Examples:
    >>> from ttp_rl.envs.experts.plug_in import PlugInExpert
    >>> report = evaluate_policy(lambda: PlugInExpert(seed=0), episodes=50,
    ...                          out_path="outputs/eval_expert.json")  # doctest: +SKIP
    >>> report["splits"]["id"]["success_rate"]  # doctest: +SKIP
"""

from __future__ import annotations

import json
import logging
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttp_rl import keys
from ttp_rl.progress import Progress

__all__ = ["PLUG_IN_SPLITS", "wilson_interval", "mean_interval", "evaluate_policy",
           "TouchZeroed", "task_policy_factory", "evaluate_task", "main"]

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
    episodes: int = 50,
    seed: int = 0,
    metrics: Sequence[str] = _DEFAULT_METRICS,
    env_kwargs: Mapping | None = None,
    reconfigure: bool = True,
    out_path: str | Path | None = None,
    on_batch: Callable[[str, TensorDictBase], None] | None = None,
) -> dict:
    """Run ``episodes`` episodes of a policy on each split and summarise them.

    Args:
        policy_factory: builds a fresh policy per split (a TensorDict module reading the env's
            keys and writing the unified ``"action"``; ``None``: TorchRL's random policy over
            the env's action spec).

    Keyword Args:
        splits: split name -> env id.
        episodes: episodes per split.
        seed: the fixed seed of every split's env: episode ``i`` of a split starts from the same
            state for every policy.
        metrics: info entries summarised (read at each episode's last step).
        env_kwargs: keyword arguments of :func:`ttp_rl.envs.transforms.make_tactile_env`.
        reconfigure: rebuild the scene at every reset (``reconfigure_on_reset``, unless
            ``env_kwargs`` sets it): episode ``i``'s outcome depends on the seed alone, not on
            float-level physics state the policy's earlier episodes left behind (without it the
            same policy measured 6/10 or 3/10 after a float-level change; slower by one scene
            rebuild an episode).
        out_path: write the report there as JSON.
        on_batch: called as ``on_batch(split, batch)`` with every collected rollout batch
            ``[T]`` (e.g. to log it with :func:`ttp_rl.viz.log_rollout`).

    Returns:
        ``{"seed", "episodes", "splits": {name: {"env_id", "success_rate", "metrics",
        "faults", "per_episode"}}}`` (``faults``: the episodes that ended in a physics fault, and
        those with clipped controller actions).
    """
    from torchrl.collectors import Collector

    from ttp_rl.envs.env_state import episode_seeds
    from ttp_rl.envs.transforms import make_tactile_env

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    report: dict = {"seed": seed, "episodes": episodes, "splits": {}}
    env_kwargs = {"reconfigure_on_reset": bool(reconfigure), **dict(env_kwargs or {})}
    for split, env_id in splits.items():
        env = make_tactile_env(env_id, **env_kwargs)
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
        bar = Progress(f"evaluating {split} ({env_id})", total=episodes, unit="episode")
        try:
            for batch in collector:
                if on_batch is not None:
                    on_batch(split, batch)
                new = _episodes_from_batch(batch, metrics, lengths)[: episodes - len(results)]
                results.extend(new)
                if new:
                    bar.update(len(new))
                    wins = sum(r["success"] for r in results)
                    bar.set_postfix(success_rate=f"{wins / len(results):.2f}")
                if len(results) >= episodes:
                    break
        finally:
            bar.close()
            collector.shutdown()
            if not env.is_closed:
                env.close()
        results = results[:episodes]
        for row, ep_seed in zip(results, episode_seeds(seed, len(results)), strict=True):
            row["seed"] = ep_seed  # one env, episodes in order: episode i's own seed
        summary = {
            "env_id": env_id,
            "success_rate": wilson_interval(sum(r["success"] for r in results), len(results)),
            "metrics": {
                name: mean_interval([r[name] for r in results])
                for name in metrics
                if all(name in r for r in results)
            },
            # episodes a fault ended or touched: physics blow-ups, clipped controller actions
            "faults": {"physics_unstable": sum(r["physics_unstable"] for r in results),
                       "action_clipped": sum(r["action_clip_count"] > 0 for r in results)},
            "per_episode": results,
        }
        logger.info("%s (%s): success %.2f", split, env_id, summary["success_rate"]["mean"])
        report["splits"][split] = summary
    if out_path is not None:
        path = Path(out_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=2) + "\n")
    return report


class TouchZeroed(TensorDictModuleBase):
    """A policy that sees no touch: the unified touch, its history, every native reading and
    the task's tactile ``info`` entries zeroed (the availability flags kept: the hand has a
    sensor, it reads nothing), proprioception and everything else unchanged.

    Args:
        policy: the policy (e.g. a scripted expert).

    Keyword Args:
        touch_info: the task's ``info`` entries that are tactile readings
            (:attr:`~ttp_rl.envs.task_spec.TaskSpec.touch_info`).
    """

    def __init__(self, policy, *, touch_info=()) -> None:
        super().__init__()
        self.policy = policy
        self.touch_info = [(keys.ENV_INFO_KEY, name) for name in touch_info]
        self.in_keys, self.out_keys = list(policy.in_keys), list(policy.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        seen = tensordict.copy()  # a shallow copy: the zeroed entries are new tensors
        for key in (keys.TACTILE_KEY, keys.TACTILE_HISTORY_KEY, *self.touch_info):
            value = seen.get(key, None)
            if value is not None:
                seen.set(key, torch.zeros_like(value))
        native = seen.get(keys.TACTILE_NATIVE_KEY, None)
        if native is not None:
            seen.set(keys.TACTILE_NATIVE_KEY, native.apply(torch.zeros_like))
        out = self.policy(seen)
        for key in self.policy.out_keys:
            tensordict.set(key, out.get(key))
        return tensordict


POLICIES = ("expert", "expert_blind", "random")


def task_policy_factory(spec, policy: str, *, seed: int = 0) -> Callable:
    """A factory of ``policy`` (one of :data:`POLICIES`) for the task ``spec``."""
    if policy == "random":
        return lambda: None
    if policy in ("expert", "expert_blind"):
        def make():
            expert = spec.make_expert(seed=seed, embodiment=spec.embodiment)
            if policy == "expert":
                return expert
            return TouchZeroed(expert, touch_info=spec.touch_info)

        return make
    raise ValueError(f"unknown policy {policy!r}; expected one of {list(POLICIES)} or the path "
                     "of a post-training checkpoint")


def _checkpoint_policy(spec, path: str, *, seed: int, autocast_dtype):
    """``(factory, env kwargs, report entry)`` of a checkpoint's policy on the task ``spec``;
    each ``factory()`` call (once per split) re-seeds the torch RNG with ``seed``."""
    from ttp_rl.envs.checkpoint_policy import load_checkpoint_policy

    ck = load_checkpoint_policy(path)
    ck.check_task(spec)

    def make():
        torch.manual_seed(seed)  # the sampler's noise: episode i of a split is reproducible
        return ck.make_actor(autocast_dtype=autocast_dtype)

    entry = {"path": str(ck.path), "step": ck.step, "tactile": ck.tactile,
             "replan_interval": ck.replan_interval}
    return make, ck.env_kwargs, entry


def evaluate_task(task: str, *, policy: str = "expert", episodes: int = 50, seed: int = 0,
                  split: str | None = None, env_kwargs: Mapping | None = None,
                  reconfigure: bool = True, out_path: str | Path | None = None,
                  autocast_dtype: torch.dtype | None = None) -> dict:
    """:func:`evaluate_policy` of ``policy`` on a registered task's splits.

    Args:
        task: a task name or env id (:func:`ttp_rl.envs.tasks.get_task`).

    Keyword Args:
        policy: ``expert``, ``expert_blind``, ``random`` or the path of a post-training
            checkpoint (:func:`ttp_rl.envs.checkpoint_policy.load_checkpoint_policy`; its env
            keyword arguments, updated with ``env_kwargs``; ``ValueError`` naming both tasks
            when it was trained on another task or embodiment).
        episodes, seed, env_kwargs, reconfigure, out_path: as :func:`evaluate_policy` (a
            checkpoint's flow sampling is seeded with ``seed`` at each split's start, the
            caller's torch RNG state restored afterwards).
        split: ``"id"`` or ``"ood"`` (``None``: both, where the task has an OOD split).
        autocast_dtype: a checkpoint policy's CPU autocast dtype (``None``: fp32).

    Returns:
        :func:`evaluate_policy`'s report with ``task`` and ``policy`` (and, for a checkpoint,
        ``checkpoint``: the folder read, its step, tactile, replan interval) added.
    """
    from ttp_rl.envs.tasks import get_task

    spec = get_task(task)
    splits = spec.splits
    if split is not None:
        if split not in splits:
            raise ValueError(f"task {spec.name!r} has splits {list(splits)}, not {split!r}")
        splits = {split: splits[split]}
    extra = {}
    if policy in POLICIES:
        factory, kwargs = task_policy_factory(spec, policy, seed=seed), {}
        if policy == "random":
            kwargs["unified_action"] = False  # uniform over the controller's bounds
    else:
        factory, kwargs, extra["checkpoint"] = _checkpoint_policy(
            spec, policy, seed=seed, autocast_dtype=autocast_dtype)
    kwargs = {**kwargs, **dict(env_kwargs or {})}
    with torch.random.fork_rng(devices=[]):
        report = evaluate_policy(factory, splits=splits, episodes=episodes, seed=seed,
                                 metrics=spec.metrics, env_kwargs=kwargs,
                                 reconfigure=reconfigure, out_path=None)
    report = {"task": spec.name, "policy": str(policy), **extra, **report}
    if out_path is not None:
        path = Path(out_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=2) + "\n")
    return report


def summary(report: dict) -> dict:
    """The report without its per-episode rows (the CLI's last line)."""
    splits = {name: {k: v for k, v in s.items() if k != "per_episode"}
              for name, s in report["splits"].items()}
    return {**{k: v for k, v in report.items() if k != "splits"}, "splits": splits}


def main(argv: Sequence[str] | None = None) -> dict:
    """``python -m ttp_rl.envs.evaluate TASK --policy P|CHECKPOINT --episodes N --seed S
    [--split]``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m ttp_rl.envs.evaluate",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("task", help="task name or env id (e.g. SoftHard, SoftHard-v1)")
    parser.add_argument("--policy", default="expert",
                        help=f"{' | '.join(POLICIES)} | the path of a post-training checkpoint "
                             "(a recipes/posttrain.py run directory, its checkpoints/ folder or "
                             "one step_<N> folder)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--split", choices=("id", "ood"), default=None)
    parser.add_argument("--reconfigure", action=argparse.BooleanOptionalAction, default=True,
                        help="rebuild the scene at every reset, so that each episode depends on "
                             "its seed alone (default; --no-reconfigure: faster, episodes carry "
                             "float-level physics state from the earlier ones)")
    parser.add_argument("--out", default=None, help="write the full report (every episode) here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        from ttp_rl.envs.tasks import get_task

        spec = get_task(args.task)
    except KeyError as err:
        parser.error(str(err.args[0]))
    autocast_dtype = None
    if args.policy not in POLICIES:
        if not Path(args.policy).exists():
            parser.error(f"--policy {args.policy!r} is neither a policy name "
                         f"({', '.join(POLICIES)}) nor an existing checkpoint path")
        from ttp_rl.envs.checkpoint_policy import ACTOR_STATE_KEY, checkpoint_policy_state
        from ttp_rl.train.checkpoint import CheckpointError
        from ttp_rl.train.precision import resolve_precision

        try:  # the metadata checked before any env is built
            folder, extra = checkpoint_policy_state(args.policy)
        except CheckpointError as err:
            parser.error(f"--policy {args.policy!r}: {err}")
        trained = extra[ACTOR_STATE_KEY]
        if (trained["task"], trained["embodiment"]) != (spec.name, spec.embodiment):
            parser.error(f"--policy {args.policy!r} ({folder}) was post-trained on task "
                         f"{trained['task']!r} (embodiment {trained['embodiment']!r}), not on "
                         f"task {spec.name!r} (embodiment {spec.embodiment!r})")
        precision = resolve_precision("auto", device="cpu")  # as post-training's train.bf16=auto
        logger.info("precision %s: %s", precision.name, precision.reason)
        autocast_dtype = precision.dtype
    report = evaluate_task(args.task, policy=args.policy, episodes=args.episodes, seed=args.seed,
                           split=args.split, reconfigure=args.reconfigure, out_path=args.out,
                           autocast_dtype=autocast_dtype)
    sys.stdout.write(json.dumps(summary(report)) + "\n")  # the CLI's result: its last line
    return report


if __name__ == "__main__":
    main()
