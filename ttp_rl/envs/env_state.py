"""Per-step state and output helpers of :class:`~ttp_rl.envs.env.ManiSkillTactileEnv`.

Holds the env's per-episode bookkeeping (:class:`Episode`: fault counters, the last finite
readings, the cached SAPIEN objects the native state is read from), the quaternion conversion
of that state, the builders of the step's ``info`` entries and fault flags, and the specs of the
env's outputs (:func:`output_specs`).

Everything here works in numpy / Python floats and wraps into torch once per entry: torch's
per-call cost dominates on these small tensors. The ``"observation"`` entries' names are the
leaves of ttp_rl's ``("observation", name)`` keys (:mod:`ttp_rl.keys`), since the observations
are built as a plain dict.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, NonTensor, Unbounded

from ttp_rl import keys

__all__ = [
    "Episode",
    "all_finite",
    "any_true",
    "episode_seeds",
    "fault_flags",
    "next_episode_seed",
    "output_specs",
    "split_info",
    "unbatched_info",
]

#: ManiSkill info entries that are not task metrics (left out of ``"info"``)
INFO_SKIP = ("elapsed_steps", "reconfigure")
EMPTY = torch.Size([])
OBS = keys.OBSERVATION_KEY


def next_episode_seed(rng: np.random.Generator) -> int:
    """The ManiSkill seed of an env's next episode after the first, drawn from its generator."""
    return int(rng.integers(2**31))


def episode_seeds(seed: int, count: int) -> list[int]:
    """The ManiSkill seeds of the first ``count`` episodes of an env given ``set_seed(seed)``:
    ``seed`` itself, then :func:`next_episode_seed` draws of ``numpy.random.default_rng(seed)``
    (the env's rule): episode ``i`` run alone from ``set_seed(episode_seeds(seed, i + 1)[i])``
    starts from the same state."""
    rng = np.random.default_rng(int(seed))
    return [int(seed)] + [next_episode_seed(rng) for _ in range(count - 1)]


def _leaf(key) -> str:
    """The entry name of an ``("observation", name)`` key (observations are built as a dict)."""
    if not (isinstance(key, tuple) and len(key) == 2 and key[0] == OBS):
        raise ValueError(f"expected an ('observation', name) key, got {key!r}")
    return key[1]


STATE, STATE_MASK = _leaf(keys.STATE_KEY), _leaf(keys.STATE_MASK_KEY)
TACTILE, AVAILABLE = _leaf(keys.TACTILE_KEY), _leaf(keys.TACTILE_AVAILABLE_KEY)
NATIVE, IMAGE = _leaf(keys.TACTILE_NATIVE_KEY), _leaf(keys.IMAGE_KEY)

#: ``x.any()`` without numpy's Python-level method wrapper (a per-step cost on small arrays)
any_true = np.logical_or.reduce


def all_finite(a: np.ndarray) -> bool:
    """``np.isfinite(a).all()``, without numpy's Python-level ``all`` wrapper."""
    return bool(np.logical_and.reduce(np.isfinite(a), axis=None))


class Episode:
    """The env's per-step bookkeeping, in a plain object: attribute writes on the env (an
    ``nn.Module``) cost microseconds each. The native state is read by the env's
    :class:`~ttp_rl.envs.robot_io.RobotIO`."""

    __slots__ = ("unstable", "clip_count", "nonfinite_run", "last_state", "last_fields",
                 "last_image", "last_info", "elapsed_np")

    def __init__(self) -> None:
        self.unstable, self.clip_count, self.nonfinite_run = False, 0, 0
        self.last_state, self.last_fields, self.last_image = None, {}, None
        self.last_info: dict = {}  # the last sane step's info entries
        self.elapsed_np = None

    def bind(self, ms_env) -> None:
        """Cache what is read every step (after each reset: a reconfiguration rebuilds it)."""
        # ManiSkill's step counter [1] (a CPU tensor), written through numpy: cheaper than torch
        self.elapsed_np = ms_env.elapsed_steps.numpy()


def split_info(info: dict) -> tuple[dict, bool]:
    """The ``"info"`` entries (ManiSkill's env batch of 1 dropped) and whether the task's
    float metrics (object poses, forces) are all finite (one numpy check for all)."""
    out, floats = {}, []
    for name, value in info.items():
        if isinstance(value, torch.Tensor):
            if name not in INFO_SKIP:
                out[name] = value[0]
            if value.dtype.is_floating_point:
                floats.append(value.numpy())  # CPU, shares memory
    return out, not floats or all_finite(np.concatenate(floats, axis=None))


def unbatched_info(ms_env, obs_mode: str) -> bool:
    """Whether the env may read the task's info through its ``evaluate_unbatched()``.

    That returns ``(entries, finite)``: the same entries and finiteness as :func:`split_info` of
    ``get_info()``, built without the env batch. Not where ``get_info`` is overridden (it could
    add entries) nor with images (ManiSkill's ``get_obs`` takes its info).
    """
    from mani_skill.envs.sapien_env import BaseEnv

    if obs_mode != "state" or type(ms_env).get_info is not BaseEnv.get_info:
        return False
    return callable(getattr(ms_env, "evaluate_unbatched", None))


def fault_flags(
    clipped: bool, clip_count: int, nonfinite: bool, unstable: bool, into: dict | None = None
) -> dict:
    """The fault flags of ``info``: new 0-dim tensors (bool, long, bool, bool), added to ``into``
    (the step's other ``info`` entries) or to a new dict; returns it."""
    out = {} if into is None else into
    out["action_clipped"] = torch.from_numpy(np.array(clipped))
    out["action_clip_count"] = torch.from_numpy(np.array(clip_count, np.int64))
    out["action_nonfinite"] = torch.from_numpy(np.array(nonfinite))
    out["physics_unstable"] = torch.from_numpy(np.array(unstable))
    return out


def output_specs(
    td: TensorDictBase,
    obs_mode: str,
    ranges: dict[str, tuple[float, float]],
    instruction: str,
    low: torch.Tensor | dict[str, torch.Tensor],
    high: torch.Tensor | dict[str, torch.Tensor],
) -> tuple[Composite, Bounded | Composite, Unbounded, Composite]:
    """The env's ``(observation, action, reward, done)`` specs, shaped after its reset output
    ``td`` (``ranges``: sensor uid -> its reading's ``(low, high)`` bounds; ``low`` / ``high``:
    the controller's action bounds ``[A]``, or per agent of a two-arm task a dict of them: the
    action spec is then a ``Composite`` with one entry per agent)."""
    from ttp_rl.spaces.embodiments import EMBODIMENTS

    obs = Composite(
        {
            keys.STATE_KEY: Unbounded((keys.ACTION_DIM,)),
            keys.STATE_MASK_KEY: Binary(n=keys.ACTION_DIM, dtype=torch.bool),
            keys.TACTILE_KEY: Bounded(0.0, 1.0, (keys.NUM_HANDS, keys.NUM_TAXELS)),
            keys.TACTILE_AVAILABLE_KEY: Binary(n=keys.NUM_HANDS, dtype=torch.bool),
        },
    )
    if ranges:
        native = td.get(keys.TACTILE_NATIVE_KEY)  # uid -> the sensor's reading
        obs[keys.TACTILE_NATIVE_KEY] = Composite(
            {uid: Bounded(lo, hi, native.get(uid).shape) for uid, (lo, hi) in ranges.items()})
    if obs_mode == "rgb":
        img = td.get(keys.IMAGE_KEY)
        obs[keys.IMAGE_KEY] = Bounded(0, 255, img.shape, dtype=torch.uint8)
    obs[keys.INSTRUCTION_KEY] = NonTensor(shape=(), example_data=instruction)
    obs[keys.EMBODIMENT_KEY] = Categorical(len(EMBODIMENTS), shape=(), dtype=torch.long)
    info = Composite()
    for name, value in td.get(keys.ENV_INFO_KEY).items():
        if value.dtype == torch.bool:
            info[name] = Categorical(2, shape=value.shape, dtype=torch.bool)
        elif value.dtype == torch.long:
            info[name] = Unbounded(value.shape, dtype=torch.long)
        else:
            info[name] = Unbounded(value.shape, dtype=value.dtype)
    obs[keys.ENV_INFO_KEY] = info
    done = Composite(
        done=Binary(1, (1,), dtype=torch.bool),
        terminated=Binary(1, (1,), dtype=torch.bool),
        truncated=Binary(1, (1,), dtype=torch.bool),
    )
    if isinstance(low, dict):  # two arms: agent key -> its controller's bounds
        action = Composite({k: Bounded(low[k], high[k], low[k].shape) for k in low})
    else:
        action = Bounded(low, high, low.shape)
    return obs, action, Unbounded((1,)), done
