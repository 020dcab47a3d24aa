"""``ManiSkillTactileEnv``: a TorchRL ``EnvBase`` over a ManiSkill task on the CPU backend.

One ManiSkill env (``num_envs=1``, ``sim_backend="physx_cpu"``: CPU physics runs one env per
process) behind TorchRL's API; vectorise with :class:`~torchrl.envs.ParallelEnv` /
:class:`~torchrl.envs.SerialEnv`. Observations use ttp_rl's keys (:mod:`ttp_rl.keys`):

==================================  =============================================================
key                                 value
==================================  =============================================================
``("observation", "state")``        float ``[200]``: unified state (the embodiment's adapter)
``("observation", "state_mask")``   bool ``[200]``
``("observation", "tactile")``      float ``[hands, 351]``: unified touch in [0, 1]
``("observation", "tactile_available")``  bool ``[hands]``
``("observation", "tactile_native")``     float ``[P, H, W]``: the sensor's native reading
``("observation", "image")``        uint8 ``[V, 3, H, W]`` (``obs_mode="rgb"`` only)
``"language_instruction"``          str (the task's instruction)
``"embodiment_id"``                 long ``[]``
``("info", ...)``                   task metrics (``success``, distances, contact forces) and the
                                    fault flags ``action_clipped``, ``action_clip_count``,
                                    ``action_nonfinite``, ``physics_unstable``
==================================  =============================================================

The action is the ManiSkill controller's (``control_mode``); :class:`ttp_rl.envs.transforms.
UnifiedActionTransform` puts the unified 200-dim action in front of it.

Faults (never silent): an out-of-bounds action is clipped to the controller's limits and counted
(``info.action_clipped`` / ``action_clip_count``); a non-finite action is not sent (the robot
holds its last targets), the step is flagged (``info.action_nonfinite``) and
``max_nonfinite_actions`` in a row truncate the episode; a non-finite simulator state truncates
the episode with ``info.physics_unstable`` (the observation then repeats the last finite one),
so a collector resets and goes on.

The step calls ManiSkill's ``_step_action`` / ``get_info`` directly rather than ``env.step``: the
flattened ManiSkill observation is not needed (the unified state is built from the robot), which
saves its cost. The outputs are built without per-entry checks (they are made with the specs'
shapes), and ``step_mdp`` is specialised to this env's layout (:class:`OwnLayoutStepMDP`, same
result as TorchRL's generic one, which it falls back to for any other layout).
"""

from __future__ import annotations

import logging
import math

import numpy as np
import torch
from tensordict import NonTensorData, TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from ttp_rl import keys
from ttp_rl.envs.step_mdp import OwnLayoutStepMDP

__all__ = ["ManiSkillTactileEnv", "quat_to_axis_angle"]

logger = logging.getLogger(__name__)

_INFO_SKIP = ("elapsed_steps", "reconfigure")
_EMPTY = torch.Size([])
#: False / True as 0-dim and [1] bool tensors (cloned per step: cheaper than torch.tensor)
_FLAG0 = {b: torch.tensor(b) for b in (False, True)}
_FLAG1 = {b: torch.tensor([b]) for b in (False, True)}
_OBS = keys.OBSERVATION_KEY


def _leaf(key) -> str:
    """The entry name of an ``("observation", name)`` key (observations are built as a dict)."""
    if not (isinstance(key, tuple) and len(key) == 2 and key[0] == _OBS):
        raise ValueError(f"expected an ('observation', name) key, got {key!r}")
    return key[1]


_STATE, _STATE_MASK = _leaf(keys.STATE_KEY), _leaf(keys.STATE_MASK_KEY)
_TACTILE, _AVAILABLE = _leaf(keys.TACTILE_KEY), _leaf(keys.TACTILE_AVAILABLE_KEY)
_NATIVE, _IMAGE = _leaf(keys.TACTILE_NATIVE_KEY), _leaf(keys.IMAGE_KEY)
_FINGER_MAX = 0.04  # panda finger joint range [0, 0.04] m -> gripper opening [0, 1]


def _axis_angle_np(q) -> np.ndarray:
    """Axis-angle ``[3]`` of one ``(w, x, y, z)`` quaternion (numpy)."""
    w, xyz = float(q[0]), np.asarray(q[1:], np.float64)
    if w < 0:
        w, xyz = -w, -xyz
    s = float(np.linalg.norm(xyz))
    if s < 1e-8:
        return xyz * 2.0
    return xyz * (2.0 * math.atan2(s, w) / s)


def quat_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """Axis-angle ``[*B, 3]`` of ``(w, x, y, z)`` unit quaternions ``[*B, 4]`` (angle in [0, pi])."""
    q = torch.where(q[..., :1] < 0, -q, q)
    xyz = q[..., 1:]
    s = xyz.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, q[..., :1])
    scale = torch.where(s > 1e-8, angle / s.clamp_min(1e-12), torch.full_like(s, 2.0))
    return xyz * scale


class ManiSkillTactileEnv(EnvBase):
    """A ManiSkill task (ttp_rl's tactile tasks or ManiSkill's own) as a TorchRL env.

    Args:
        env_id: the registered task id, e.g. ``"TactilePlugIn-v1"``.

    Keyword Args:
        obs_mode: ``"state"`` (no rendering) or ``"rgb"`` (adds the camera images).
        control_mode: the ManiSkill controller (``"pd_ee_pose"``: absolute tcp pose + gripper).
        embodiment: name in :mod:`ttp_rl.spaces.embodiments` (``"franka_gripper"``).
        instruction: language instruction (default: the task's ``instruction`` attribute).
        max_episode_steps: episode length (default: the task's registered one).
        max_nonfinite_actions: consecutive non-finite actions that end the episode.
        tactile_projector: module mapping the native reading to ``[351]`` (default: the
            embodiment's from :func:`ttp_rl.spaces.tactile_robot.make_tactile_projector`).
        env_kwargs: extra keyword arguments of the ManiSkill task (e.g. ``clearance=1e-3``).
        seed: seeds the episodes until :meth:`set_seed` is called (every episode gets an
            explicit ManiSkill seed, so rollouts are reproducible).
        device: torch device of the outputs (the simulator runs on the CPU).

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = ManiSkillTactileEnv("TactilePlugIn-v1")  # doctest: +SKIP
        >>> check_env_specs(env)  # doctest: +SKIP
    """

    batch_locked = True

    def __init__(
        self,
        env_id: str,
        *,
        obs_mode: str = "state",
        control_mode: str = "pd_ee_pose",
        embodiment: str = "franka_gripper",
        instruction: str | None = None,
        max_episode_steps: int | None = None,
        max_nonfinite_actions: int = 3,
        tactile_projector: torch.nn.Module | None = None,
        env_kwargs: dict | None = None,
        seed: int = 0,
        device: torch.device | str = "cpu",
    ) -> None:
        if obs_mode not in ("state", "rgb"):
            raise ValueError(f"obs_mode must be 'state' or 'rgb', got {obs_mode!r}")
        super().__init__(device=device, batch_size=torch.Size([]))
        from ttp_rl.envs.tasks import task_module

        task_module(env_id)  # registers it; ensures Vulkan and the asset settings
        import gymnasium as gym

        from ttp_rl.spaces.embodiments import embodiment_id, get_embodiment

        self.env_id, self.obs_mode, self.control_mode = env_id, obs_mode, control_mode
        kwargs = dict(env_kwargs or {})
        try:
            self._gym = gym.make(
                env_id,
                num_envs=1,
                obs_mode=obs_mode,
                control_mode=control_mode,
                sim_backend="physx_cpu",
                render_backend="cpu",
                reward_mode="sparse",
                **kwargs,
            )
        except gym.error.Error as err:
            raise ValueError(f"cannot make ManiSkill env {env_id!r}: {err}") from err
        self.ms_env = self._gym.unwrapped
        from mani_skill.utils.registration import REGISTERED_ENVS

        registered = (
            REGISTERED_ENVS[env_id].max_episode_steps if env_id in REGISTERED_ENVS else None
        )
        self.max_episode_steps = int(max_episode_steps or registered or 200)
        self.max_nonfinite_actions = int(max_nonfinite_actions)
        self.embodiment = get_embodiment(embodiment)
        self._embodiment_id = embodiment_id(embodiment)
        self._embodiment_tensor = torch.tensor(self._embodiment_id)
        self.instruction = instruction or getattr(self.ms_env, "instruction", env_id)
        # one immutable NonTensorData shared by every step's output (building one costs ~0.1 ms)
        self._instruction_data = NonTensorData(
            self.instruction, batch_size=_EMPTY, device=self.device
        )
        self._hand = (
            keys.HAND_NAMES.index(self.embodiment.tactile_hands[0])
            if (self.embodiment.tactile_hands)
            else None
        )
        if tactile_projector is None and self.sensor is not None:
            from ttp_rl.spaces.tactile_robot import make_tactile_projector

            # the env checks the reading is finite and the field model keeps it in
            # [0, saturation]: the projector's own (host-syncing) checks would repeat that
            tactile_projector = make_tactile_projector(
                self.embodiment.tactile_sensor,
                pad_shape=tuple(self.sensor.config.grid),
                validate=False,
            )
        self.projector = tactile_projector
        self._state_mask = self.embodiment.state_mask()
        self._available = self.embodiment.tactile_available() & torch.tensor(
            [self.sensor is not None] * keys.NUM_HANDS
        )
        space = self.ms_env.single_action_space
        self._low = torch.as_tensor(space.low, dtype=torch.float32)
        self._high = torch.as_tensor(space.high, dtype=torch.float32)
        self._seed: int | None = None
        self._rng = np.random.default_rng(int(seed))
        self._make_specs()

    @property
    def sensor(self):
        """The task's tactile sensor (rebuilt by ManiSkill when the scene is reconfigured)."""
        return getattr(self.ms_env, "tactile", None)

    # -- specs -----------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        td = self._reset(None)
        obs = Composite(
            {
                keys.STATE_KEY: Unbounded((keys.ACTION_DIM,)),
                keys.STATE_MASK_KEY: Binary(n=keys.ACTION_DIM, dtype=torch.bool),
                keys.TACTILE_KEY: Bounded(0.0, 1.0, (keys.NUM_HANDS, keys.NUM_TAXELS)),
                keys.TACTILE_AVAILABLE_KEY: Binary(n=keys.NUM_HANDS, dtype=torch.bool),
            },
        )
        if self.sensor is not None:
            native = td.get(keys.TACTILE_NATIVE_KEY)
            obs[keys.TACTILE_NATIVE_KEY] = Bounded(0.0, self.sensor.model.saturation, native.shape)
        if self.obs_mode == "rgb":
            img = td.get(keys.IMAGE_KEY)
            obs[keys.IMAGE_KEY] = Bounded(0, 255, img.shape, dtype=torch.uint8)
        obs[keys.INSTRUCTION_KEY] = NonTensor(shape=(), example_data=self.instruction)
        obs[keys.EMBODIMENT_KEY] = Categorical(len(_registry()), shape=(), dtype=torch.long)
        info = Composite()
        for name, value in td.get(keys.ENV_INFO_KEY).items():
            if value.dtype == torch.bool:
                info[name] = Categorical(2, shape=value.shape, dtype=torch.bool)
            elif value.dtype == torch.long:
                info[name] = Unbounded(value.shape, dtype=torch.long)
            else:
                info[name] = Unbounded(value.shape, dtype=value.dtype)
        obs[keys.ENV_INFO_KEY] = info
        self.observation_spec = obs
        self.action_spec = Bounded(self._low, self._high, self._low.shape)
        self.reward_spec = Unbounded((1,))
        self.done_spec = Composite(
            done=Binary(1, (1,), dtype=torch.bool),
            terminated=Binary(1, (1,), dtype=torch.bool),
            truncated=Binary(1, (1,), dtype=torch.bool),
        )

    # -- observation -------------------------------------------------------------------------------
    def _bind_sim(self) -> None:
        """Cache the SAPIEN objects read every step (after each reset: a reconfiguration
        rebuilds them)."""
        agent = self.ms_env.agent
        self._robot_px = agent.robot._objs[0]  # the articulation (CPU physics, one env)
        self._root_px = agent.robot.root._objs[0]
        self._tcp_px = agent.tcp._objs[0]

    def _native_vec(self) -> np.ndarray:
        """float64 ``[native_dim]``: see :meth:`native_state`."""
        qpos = self._robot_px.qpos  # [9] numpy
        rel = self._root_px.entity_pose.inv() * self._tcp_px.entity_pose
        grip = (qpos[7] + qpos[8]) / (2 * _FINGER_MAX)
        return np.concatenate([qpos[:7], rel.p, _axis_angle_np(rel.q), [grip]])  # [14]

    def native_state(self) -> torch.Tensor:
        """The embodiment's native state ``[native_dim]``: arm joints, tcp pose in the robot
        root frame (position, axis-angle), gripper opening in [0, 1]."""
        return torch.from_numpy(self._native_vec().astype(np.float32))  # [14]

    def _observe(self, info: dict) -> tuple[TensorDictBase, bool]:
        """The ``"observation"`` entries and whether the simulator state is finite."""
        vec = self._native_vec()
        finite = bool(np.isfinite(vec).all())
        if finite:
            native = torch.from_numpy(vec.astype(np.float32))  # [14]
            state = self.embodiment.to_unified(native, validate=False)  # [200]
        else:
            state = self._last_state
        obs = {_STATE: state, _STATE_MASK: self._state_mask, _AVAILABLE: self._available}
        tactile = torch.zeros(keys.NUM_HANDS, keys.NUM_TAXELS)  # [hands, 351]
        sensor = self.sensor
        if sensor is not None:
            field = sensor.get_obs()["field"][0]  # [P, H, W]
            if not bool(np.isfinite(field.numpy()).all()):
                finite = False
                field = self._last_field
            if field.any():
                tactile[self._hand] = self.projector(field)
            obs[_NATIVE] = field
            self._last_field = field
        obs[_TACTILE] = tactile
        if self.obs_mode == "rgb":
            data = self.ms_env.get_obs(info)["sensor_data"]
            imgs = [cam["rgb"][0].permute(2, 0, 1) for cam in data.values()]  # [3, H, W] each
            obs[_IMAGE] = torch.stack(imgs)  # [V, 3, H, W]
        if finite:  # the task's float metrics (object poses, forces) must be finite too
            floats = [
                v.numpy().reshape(-1)
                for v in info.values()
                if isinstance(v, torch.Tensor) and v.is_floating_point()
            ]
            finite = not floats or bool(np.isfinite(np.concatenate(floats)).all())
        self._last_state = state
        return TensorDict._new_unsafe(obs, batch_size=_EMPTY, device=self.device), finite

    def _pack(self, obs, info: dict, flags: dict, reward, done, terminated, truncated):
        """The step's / reset's output TensorDict.

        Built with ``TensorDict._new_unsafe``: every entry is made here with the specs' shapes
        and dtypes (see :meth:`_make_specs`), so the per-entry checks are skipped.
        """
        device = self.device
        info_out = {
            name: value[0]  # drop ManiSkill's env batch of 1
            for name, value in info.items()
            if name not in _INFO_SKIP and isinstance(value, torch.Tensor)
        }
        info_out.update(flags)
        source = {
            _OBS: obs,
            keys.INSTRUCTION_KEY: self._instruction_data,  # immutable, shared by every step
            keys.EMBODIMENT_KEY: self._embodiment_tensor,
            keys.ENV_INFO_KEY: TensorDict._new_unsafe(info_out, batch_size=_EMPTY, device=device),
            "done": _FLAG1[done].clone(),
            "terminated": _FLAG1[terminated].clone(),
            "truncated": _FLAG1[truncated].clone(),
        }
        if reward is not None:
            source["reward"] = torch.tensor([reward])
        return TensorDict._new_unsafe(source, batch_size=_EMPTY, device=device)

    # -- EnvBase -----------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        # every episode gets an explicit seed from the env's own generator: ManiSkill would
        # otherwise draw an unseeded episode from torch's global RNG
        if self._seed is not None:
            seed, self._seed = self._seed, None
        else:
            seed = int(self._rng.integers(2**31))
        # after a physics blow-up, rebuild the scene rather than trust PhysX's state
        options = {"reconfigure": True} if getattr(self, "_unstable", False) else None
        _, info = self.ms_env.reset(seed=seed, options=options)
        self._bind_sim()
        self._unstable = False
        self._clip_count = 0
        self._nonfinite_run = 0
        self._last_field = None
        obs, _ = self._observe(info)
        flags = {
            "action_clipped": torch.tensor(False),
            "action_clip_count": torch.tensor(0),
            "action_nonfinite": torch.tensor(False),
            "physics_unstable": torch.tensor(False),
        }
        return self._pack(obs, info, flags, None, False, False, False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION_KEY).to("cpu", torch.float32)
        u = self.ms_env
        nonfinite = not bool(np.isfinite(action.numpy()).all())
        clipped = False
        if nonfinite:
            self._nonfinite_run += 1
            logger.warning(
                "%s: non-finite action %s at step %d not sent; the robot holds",
                self.env_id,
                action.tolist(),
                int(u.elapsed_steps[0]),
            )
            u._step_action(None)  # advance time with the previous drive targets
        else:
            self._nonfinite_run = 0
            low, high = self._low, self._high
            if bool(((action < low) | (action > high)).any()):
                clipped = True
                self._clip_count += 1
                action = torch.minimum(torch.maximum(action, low), high)
            u._step_action(action[None])
        u._elapsed_steps += 1
        info = u.get_info()
        obs, finite = self._observe(info)
        self._unstable = not finite
        success = bool(info["success"][0]) if "success" in info else False
        fail = bool(info["fail"][0]) if "fail" in info else False
        elapsed = int(u.elapsed_steps[0])
        terminated = (success or fail) and finite
        truncated = (
            not finite
            or elapsed >= self.max_episode_steps
            or self._nonfinite_run >= self.max_nonfinite_actions
        )
        if not finite:
            logger.warning(
                "%s: non-finite simulator state at step %d; truncating", self.env_id, elapsed
            )
        flags = {
            "action_clipped": _FLAG0[clipped].clone(),
            "action_clip_count": torch.tensor(self._clip_count),
            "action_nonfinite": _FLAG0[nonfinite].clone(),
            "physics_unstable": _FLAG0[not finite].clone(),
        }
        done = terminated or truncated
        return self._pack(obs, info, flags, float(success), done, terminated, truncated)

    @property
    def _step_mdp(self):
        """TorchRL's ``step_mdp`` for this env: :class:`OwnLayoutStepMDP` (cached as TorchRL
        caches its own while the specs are locked)."""
        if not self.is_spec_locked:
            return OwnLayoutStepMDP(self)
        cache = self.__dict__.setdefault("_cache", {})
        fn = cache.get("_step_mdp")
        if fn is None:
            fn = cache["_step_mdp"] = OwnLayoutStepMDP(self)
        return fn

    def _set_seed(self, seed: int | None) -> None:
        """The next episode uses ``seed``; later ones draw theirs from a generator seeded by it."""
        self._seed = None if seed is None else int(seed)
        self._rng = np.random.default_rng(self._seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        gym_env = getattr(self, "_gym", None)
        if gym_env is not None:
            gym_env.close()
            self._gym = None
        super().close(raise_if_closed=raise_if_closed)


def _registry() -> dict:
    from ttp_rl.spaces.embodiments import EMBODIMENTS

    return EMBODIMENTS
