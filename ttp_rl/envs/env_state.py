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

import math

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, NonTensor, Unbounded

from ttp_rl import keys

__all__ = [
    "Episode",
    "all_finite",
    "any_true",
    "axis_angle",
    "fault_flags",
    "output_specs",
    "split_info",
    "unbatched_info",
]

#: ManiSkill info entries that are not task metrics (left out of ``"info"``)
INFO_SKIP = ("elapsed_steps", "reconfigure")
EMPTY = torch.Size([])
OBS = keys.OBSERVATION_KEY
FINGER_MAX = 0.04  # panda finger joint range [0, 0.04] m -> gripper opening [0, 1]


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


def axis_angle(q) -> tuple[float, float, float]:
    """Axis-angle of one ``(w, x, y, z)`` quaternion (numpy ``[4]``), as Python floats."""
    w, x, y, z = q.tolist()
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-8:
        return x * 2.0, y * 2.0, z * 2.0
    k = 2.0 * math.atan2(s, w) / s
    return x * k, y * k, z * k


class Episode:
    """The env's per-step bookkeeping, in a plain object: attribute writes on the env (an
    ``nn.Module``) cost microseconds each."""

    __slots__ = (
        "unstable", "clip_count", "nonfinite_run", "last_state", "last_field",
        "robot_px", "root_px", "tcp_px", "elapsed_np",
    )  # fmt: skip

    def __init__(self) -> None:
        self.unstable, self.clip_count, self.nonfinite_run = False, 0, 0
        self.last_state = self.last_field = None
        self.robot_px = self.root_px = self.tcp_px = self.elapsed_np = None

    def bind(self, ms_env) -> None:
        """Cache the SAPIEN objects read every step (after each reset: a reconfiguration
        rebuilds them)."""
        agent = ms_env.agent
        self.robot_px = agent.robot._objs[0]  # the articulation (CPU physics, one env)
        self.root_px = agent.robot.root._objs[0]
        self.tcp_px = agent.tcp._objs[0]
        # ManiSkill's step counter [1] (a CPU tensor), written through numpy: cheaper than torch
        self.elapsed_np = ms_env.elapsed_steps.numpy()

    def native_list(self) -> list[float]:
        """``native_dim`` Python floats: arm joints, tcp pose in the robot root frame (position,
        axis-angle), gripper opening in [0, 1]."""
        qpos = self.robot_px.qpos  # [9] numpy float32
        rel = self.root_px.entity_pose.inv() * self.tcp_px.entity_pose
        grip = float((qpos[7] + qpos[8]) / (2 * FINGER_MAX))
        return [*qpos[:7].tolist(), *rel.p.tolist(), *axis_angle(rel.q), grip]  # [14]

    def native_vec(self) -> np.ndarray:
        """float64 ``[native_dim]``: :meth:`native_list` as an array."""
        return np.array(self.native_list())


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
    saturation: float | None,
    instruction: str,
    low: torch.Tensor,
    high: torch.Tensor,
) -> tuple[Composite, Bounded, Unbounded, Composite]:
    """The env's ``(observation, action, reward, done)`` specs, shaped after its reset output
    ``td`` (``saturation``: the sensor's, ``None`` without one; ``low`` / ``high``: the
    controller's action bounds ``[A]``)."""
    from ttp_rl.spaces.embodiments import EMBODIMENTS

    obs = Composite(
        {
            keys.STATE_KEY: Unbounded((keys.ACTION_DIM,)),
            keys.STATE_MASK_KEY: Binary(n=keys.ACTION_DIM, dtype=torch.bool),
            keys.TACTILE_KEY: Bounded(0.0, 1.0, (keys.NUM_HANDS, keys.NUM_TAXELS)),
            keys.TACTILE_AVAILABLE_KEY: Binary(n=keys.NUM_HANDS, dtype=torch.bool),
        },
    )
    if saturation is not None:
        native = td.get(keys.TACTILE_NATIVE_KEY)
        obs[keys.TACTILE_NATIVE_KEY] = Bounded(0.0, saturation, native.shape)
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
    return obs, Bounded(low, high, low.shape), Unbounded((1,)), done
