"""Simulator-fault soak: every registered tactile task under random and adversarial actions,
through a TorchRL ``Collector``.

    python benchmarks/soak_env.py            # 10,000 steps per task
    python benchmarks/soak_env.py --quick    # a few hundred per task (the CI test's length)

For every entry of :data:`ttp_rl.envs.tasks.TASKS` (its in-distribution env id; ``--ood`` adds
the OOD ids) one :class:`~ttp_rl.envs.ManiSkillTactileEnv` (state observations, the task's own
controller and episode length) is driven by :class:`AdversarialPolicy` through
``torchrl.collectors.Collector`` (``reset_when_done``). The policy switches among seeded action
schedules every few steps, so each episode mixes them:

- ``uniform``: uniform within the controller's limits;
- ``huge``: some entries of magnitude 1e3 .. 1e9, either sign;
- ``nonfinite``: on most steps some entries NaN, +inf or -inf (runs of them end the episode);
- ``bang_bang``: every entry at its lower or upper limit, flipping every step;
- ``spiky``: uniform, with an occasional entry 10 .. 1e4 times its limit.

Counted per task, from the collected batches: the steps, the episodes (``done``), the faults the
env flagged (``info``: ``action_clipped``, ``action_nonfinite``, ``physics_unstable``), the steps
whose action-fault flags disagree with the action sent (``flags_missed``, must be 0), the
blow-ups truncated (``physics_unstable`` and ``truncated``), the blow-ups *not* truncated (must be
0), the steps whose observation, info or reward holds a NaN / inf in ANY float entry (every float
leaf of the root and of ``"next"`` but the action: ``nans_leaked``, must be 0), the largest state
magnitude seen and the steps with a state entry beyond :data:`RUNAWAY_STATE` not flagged
(``unflagged_runaways``, must be 0), and whether the collector ran to its last frame
(``collector_completed``); ``blowups``: the env's warnings naming what blew up (the first 10;
the env's per-step warnings on non-finite actions are counted, not printed, unless
``--verbose``).

The default run (10,000 steps of each of the three tasks) takes 6.5 .. 8 min on a 2-core AMD EPYC
shared with other jobs (50 .. 130 steps/s). Under these actions PlugIn's plug soon drops (the
task's ``fail``): its episodes last ~4 steps, SoftHard's ~36.

The LAST line printed is one JSON object: ``{"tasks": {name: {"env_id", "steps", "episodes",
"faults": {...}, "flags_missed": {...}, "truncated_blowups", "untruncated_blowups",
"nonfinite_action_truncations", "unflagged_runaways", "nans_leaked", "leaked_keys",
"max_abs_state", "completed", "error", "blowups", "schedules", "steps_per_s"}},
"nans_leaked_total", "untruncated_blowups_total", "unflagged_runaways_total",
"collector_completed", "seconds", "machine"}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttp_rl import keys

SCHEDULES = ("uniform", "huge", "nonfinite", "bang_bang", "spiky")
FLAGS = {
    "action_clipped": keys.ACTION_CLIPPED_KEY,
    "action_nonfinite": keys.ACTION_NONFINITE_KEY,
    "physics_unstable": keys.PHYSICS_UNSTABLE_KEY,
}
#: the flags that follow from the action alone (checked against the actions the collector sent)
FLAGS_OF_ACTION = ("action_clipped", "action_nonfinite")
#: a state entry (rad, m) beyond this is a runaway the env should have flagged
RUNAWAY_STATE = 100.0


class AdversarialPolicy(TensorDictModuleBase):
    """Writes ``"action"`` ``[A]`` from a seeded mix of :data:`SCHEDULES` (a new schedule every
    ``segment`` = 2 .. 11 steps, drawn uniformly; the counts per schedule in :attr:`counts`).

    ``low`` / ``high``: the controller's bounds ``[A]``; ``agents`` (a two-arm task): each
    agent's ``(key, slice)`` of them, the action then written as ``("action", key)`` entries.
    """

    in_keys: list = []
    out_keys = [keys.ACTION_KEY]

    def __init__(self, low: torch.Tensor, high: torch.Tensor, seed: int,
                 segment: tuple[int, int] = (2, 12), agents: list | None = None) -> None:
        super().__init__()
        self.agents = agents
        self.low, self.high = low.numpy().astype(np.float64), high.numpy().astype(np.float64)
        self.rng = np.random.default_rng(seed)
        self.segment = segment
        self.kind, self.left = SCHEDULES[0], 0
        self.phase = np.zeros(self.low.shape, bool)
        self.counts = dict.fromkeys(SCHEDULES, 0)

    def _uniform(self) -> np.ndarray:
        return self.rng.uniform(self.low, self.high)

    def _entries(self) -> np.ndarray:
        """A random non-empty subset of the action's entries (a bool mask ``[A]``)."""
        mask = self.rng.random(self.low.shape) < 0.5
        mask[self.rng.integers(mask.size)] = True
        return mask

    def next_action(self) -> np.ndarray:
        rng = self.rng
        if self.left == 0:
            self.kind = SCHEDULES[rng.integers(len(SCHEDULES))]
            self.left = int(rng.integers(*self.segment))
            self.phase = rng.random(self.low.shape) < 0.5
        self.left -= 1
        self.counts[self.kind] += 1
        a = self._uniform()
        if self.kind == "huge":
            mask = self._entries()
            a[mask] = rng.choice([-1.0, 1.0], mask.sum()) * 10.0 ** rng.uniform(3, 9, mask.sum())
        elif self.kind == "nonfinite" and rng.random() < 0.7:
            mask = self._entries()
            a[mask] = rng.choice([math.nan, math.inf, -math.inf], mask.sum())
        elif self.kind == "bang_bang":
            self.phase = ~self.phase
            a = np.where(self.phase, self.high, self.low)
        elif self.kind == "spiky" and rng.random() < 0.1:
            i = rng.integers(a.size)
            scale = max(abs(self.low[i]), abs(self.high[i]), 1.0)
            a[i] = rng.choice([-1.0, 1.0]) * scale * 10.0 ** rng.uniform(1, 4)
        return a

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = torch.from_numpy(self.next_action().astype(np.float32))
        if self.agents is None:
            return tensordict.set(keys.ACTION_KEY, a)
        for key, part in self.agents:
            tensordict.set((keys.ACTION_KEY, key), a[part])
        return tensordict


def action_layout(env) -> tuple[torch.Tensor, torch.Tensor, list | None]:
    """The env's controller bounds ``low`` / ``high`` ``[A]`` and, for a two-arm task, each
    agent's ``(key, slice)`` of them (agent order)."""
    spec = env.full_action_spec[keys.ACTION_KEY]
    if env.agent_keys is None:
        return spec.space.low, spec.space.high, None
    parts = [spec[k].space for k in env.agent_keys]
    bounds = np.cumsum([0] + [p.low.numel() for p in parts]).tolist()
    agents = [(k, slice(a, b)) for k, a, b in zip(env.agent_keys, bounds[:-1], bounds[1:])]
    return (torch.cat([p.low.reshape(-1) for p in parts]),
            torch.cat([p.high.reshape(-1) for p in parts]), agents)


def _sent_action(batch: TensorDictBase, agents: list | None) -> torch.Tensor:
    """The actions of a batch ``[T, A]`` (a two-arm task's agents concatenated)."""
    action = batch.get(keys.ACTION_KEY)
    if agents is None:
        return action
    return torch.cat([action.get(k).reshape(batch.shape[0], -1) for k, _ in agents], -1)


class _BlowUps(logging.Handler):
    """Keeps the env's blow-up warnings (what blew up, where); drops its other records (one per
    non-finite action, each counted in the report) unless ``verbose``."""

    def __init__(self, verbose: bool) -> None:
        super().__init__(logging.WARNING)
        self.verbose, self.messages = verbose, []

    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if "blew up" in message:
            self.messages.append(message)

    def __enter__(self):
        self._logger = logging.getLogger("ttp_rl.envs.env")
        self._propagate = self._logger.propagate
        self._logger.addHandler(self)
        self._logger.propagate = self.verbose
        return self

    def __exit__(self, *exc) -> None:
        self._logger.removeHandler(self)
        self._logger.propagate = self._propagate


def _nonfinite_steps(td: TensorDictBase, leaked: set) -> torch.Tensor:
    """Bool ``[T]``: the steps where any float leaf of ``td`` (a batch ``[T]``) but the action
    is NaN / inf; the names of those leaves are added to ``leaked``."""
    bad = torch.zeros(td.batch_size, dtype=torch.bool)
    for key, value in td.items(include_nested=True, leaves_only=True):
        top = key if isinstance(key, str) else key[0]
        if top == keys.ACTION_KEY or not isinstance(value, torch.Tensor):
            continue  # the action (NaN on purpose), or the instruction string
        if not value.dtype.is_floating_point:
            continue
        step_bad = ~torch.isfinite(value).reshape(value.shape[0], -1).all(-1)
        if step_bad.any():
            leaked.add(str(key))
            bad |= step_bad
    return bad


def _count(row: dict, batch: TensorDictBase, low, high, agents, leaked: set) -> None:
    """Adds a collected batch ``[T]`` to a task's row."""
    nxt = batch.get("next")
    row["steps"] += batch.numel()
    row["episodes"] += int(nxt.get("done").sum())
    flags = {k: nxt.get(key).reshape(-1) for k, key in FLAGS.items()}  # [T] each
    for k, v in flags.items():
        row["faults"][k] += int(v.sum())
    truncated = nxt.get("truncated").reshape(-1)
    unstable = flags["physics_unstable"]
    row["truncated_blowups"] += int((unstable & truncated).sum())
    row["untruncated_blowups"] += int((unstable & ~truncated).sum())
    action = _sent_action(batch, agents)  # [T, A]: what the env was sent
    finite = torch.isfinite(action).all(-1)
    outside = ((action < low) | (action > high)).any(-1) & finite
    for k, want in (("action_nonfinite", ~finite), ("action_clipped", outside)):
        row["flags_missed"][k] += int((flags[k] != want).sum())
    row["nonfinite_action_truncations"] += int(
        (flags["action_nonfinite"] & truncated & ~unstable).sum())
    bad = _nonfinite_steps(nxt, leaked) | _nonfinite_steps(batch.exclude("next"), leaked)
    row["nans_leaked"] += int(bad.sum())
    state = nxt.get(keys.STATE_KEY).nan_to_num(0.0, 0.0, 0.0).abs().amax(-1)  # [T]
    row["max_abs_state"] = max(row["max_abs_state"], float(state.max()))
    row["unflagged_runaways"] += int(((state > RUNAWAY_STATE) & ~unstable).sum())


def soak_task(env_id: str, steps: int, seed: int, frames_per_batch: int,
              verbose: bool = False) -> dict:
    """One task's soak through a ``Collector``; its row of the report (``blowups``: the env's
    warnings naming what blew up, the first 10)."""
    from torchrl.collectors import Collector

    from ttp_rl.envs import ManiSkillTactileEnv

    env = ManiSkillTactileEnv(env_id, seed=seed)
    low, high, agents = action_layout(env)  # [A] each
    policy = AdversarialPolicy(low, high, seed, agents=agents)
    collector = Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=steps,
                          reset_when_done=True, trust_policy=True,
                          auto_register_policy_transforms=False)
    row = {"env_id": env_id, "steps": 0, "episodes": 0, "faults": dict.fromkeys(FLAGS, 0),
           "flags_missed": dict.fromkeys(FLAGS_OF_ACTION, 0), "truncated_blowups": 0,
           "untruncated_blowups": 0, "nonfinite_action_truncations": 0,
           "unflagged_runaways": 0, "nans_leaked": 0, "leaked_keys": [], "max_abs_state": 0.0,
           "completed": False, "error": None}
    leaked: set = set()
    t = time.perf_counter()
    with _BlowUps(verbose) as blowups:
        try:
            for batch in collector:
                _count(row, batch, low, high, agents, leaked)
            row["completed"] = row["steps"] >= steps
        except Exception as err:  # noqa: BLE001 - the report says what stopped the collector
            row["error"] = f"{type(err).__name__}: {err}"
        finally:
            collector.shutdown()
            if not env.is_closed:
                env.close()
    seconds = time.perf_counter() - t
    row["leaked_keys"] = sorted(leaked)
    row["max_abs_state"] = round(row["max_abs_state"], 3)
    row["blowups"] = blowups.messages[:10]
    row["schedules"] = dict(policy.counts)
    row["steps_per_s"] = round(row["steps"] / seconds, 1)
    return row


def soak(steps: int, seed: int = 0, frames_per_batch: int = 200, ood: bool = False,
         tasks: list[str] | None = None, verbose: bool = False, on_row=None) -> dict:
    """Every registered task's soak (``tasks``: a subset of their names; ``on_row(name, row)``
    is called as each finishes); the report."""
    from ttp_rl.envs.tasks import TASKS, get_task
    from ttp_rl.train.precision import cpu_info

    t = time.perf_counter()
    rows = {}
    for name in tasks or list(TASKS):
        ids = [TASKS[name][1]]
        if ood:
            ids += [i for i in get_task(name).splits.values() if i not in ids]
        for env_id in ids:
            label = name if env_id == ids[0] else f"{name}:{env_id}"
            rows[label] = soak_task(env_id, steps, seed, frames_per_batch, verbose)
            if on_row is not None:
                on_row(label, rows[label])
    return {
        "tasks": rows,
        "nans_leaked_total": sum(r["nans_leaked"] for r in rows.values()),
        "untruncated_blowups_total": sum(r["untruncated_blowups"] for r in rows.values()),
        "unflagged_runaways_total": sum(r["unflagged_runaways"] for r in rows.values()),
        "collector_completed": all(r["completed"] for r in rows.values()),
        "seconds": round(time.perf_counter() - t, 1),
        "machine": cpu_info(),
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="300 steps per task")
    parser.add_argument("--steps", type=int, default=None, help="steps per task (10,000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames-per-batch", type=int, default=None,
                        help="the collector's (200; --quick 100); the steps are rounded up to a "
                             "multiple")
    parser.add_argument("--ood", action="store_true", help="also the tasks' OOD env ids")
    parser.add_argument("--task", action="append", default=None, help="only these task names")
    parser.add_argument("--verbose", action="store_true",
                        help="print the env's fault warnings (one per non-finite action)")
    args = parser.parse_args(argv)
    steps = args.steps or (300 if args.quick else 10_000)
    frames = min(args.frames_per_batch or (100 if args.quick else 200), steps)
    torch.set_num_threads(1)
    result = soak(steps, args.seed, frames, args.ood, args.task, args.verbose,
                  on_row=lambda name, row: print(f"{name}: {row}", flush=True))
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
