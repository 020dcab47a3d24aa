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
``("observation", "tactile_native", uid)``  each sensor's native reading in its own shape
                                    (gel pads ``[P, H, W]``, cell arrays ``[cells]``,
                                    3-axis fingertips ``[n_fingers, 3]``)
``("observation", "image")``        uint8 ``[V, 3, H, W]`` (``obs_mode="rgb"`` only)
``"language_instruction"``          str (the task's instruction)
``"embodiment_id"``                 long ``[]``
``("info", ...)``                   task metrics (``success``, distances, contact forces) and the
                                    fault flags ``action_clipped``, ``action_clip_count``,
                                    ``action_nonfinite``, ``physics_unstable``
==================================  =============================================================

The task's declaration (``task_spec`` on its ManiSkill class, :class:`~ttp_rl.envs.task_spec.
TaskSpec`) gives the embodiment, the controller, the instruction and the sensors; the
embodiment's :class:`~ttp_rl.envs.robot_io.RobotIO` reads the native state. Every sensor
projects into its hand's row of the unified touch (two sensors on one hand: their elementwise
maximum). The action is the ManiSkill controller's (``control_mode``): ``"action"`` ``[A]``, or
for a two-arm task (ManiSkill's multi-agent ``robot_uids``) one entry per agent,
``("action", agent_key)`` ``[A_k]`` (the env's IO is then a
:class:`~ttp_rl.envs.multi_agent_io.MultiAgentIO`; a dict missing an agent raises ``KeyError``
naming it); :class:`ttp_rl.envs.transforms.UnifiedActionTransform` puts the unified 200-dim
action in front of it.

Faults (never silent): an out-of-bounds action is clipped to the controller's limits and counted
(``info.action_clipped`` / ``action_clip_count``); a non-finite action is not sent (the robot
holds its last targets), the step is flagged (``info.action_nonfinite``) and
``max_nonfinite_actions`` in a row truncate the episode; a non-finite simulator state, or a
finite one that has blown up (:class:`~ttp_rl.envs.physics_guard.PhysicsGuard`: a joint far past
its limits, a joint or body at an unphysical speed), truncates the episode with
``info.physics_unstable`` (its info then repeats the last sane step's, as do the state and the
touch where they are non-finite or blown up; its reward is 0 and the next reset rebuilds the
scene), so a collector resets and goes on.

The step calls ManiSkill's ``_step_action`` and ``get_info`` (or the task's
``evaluate_unbatched``, its info without the env batch, where it has one) directly rather than
``env.step``: the flattened ManiSkill observation is not needed (the unified state is built from
the robot), which saves its cost. The outputs are built in numpy and wrapped once per entry
(torch's per-call cost dominates on these small tensors; the per-step state and helpers are in
:mod:`ttp_rl.envs.env_state`). By default the TensorDicts are built with tensordict's public
constructor and TorchRL's own ``step`` / ``step_mdp`` / ``any_done`` run; with
``fast_step=True`` they are built without per-entry checks and those three are specialised to
this env's layout (:mod:`ttp_rl.envs.step_mdp`: the same results, tested step by step against
the public path, on tensordict 0.14's internals).
"""

from __future__ import annotations

import logging
import math
import operator

import numpy as np
import torch
from tensordict import NonTensorData, TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase

from ttp_rl import keys
from ttp_rl.envs.env_state import (
    AVAILABLE,
    EMPTY,
    IMAGE,
    NATIVE,
    OBS,
    STATE,
    STATE_MASK,
    TACTILE,
    Episode,
    all_finite,
    any_true,
    episode_seeds,
    fault_flags,
    next_episode_seed,
    output_specs,
    split_info,
    unbatched_info,
)
from ttp_rl.envs.multi_agent_io import agent_bounds, joint_action, make_task_io
from ttp_rl.envs.physics_guard import PhysicsGuard
from ttp_rl.envs.step_mdp import (
    OwnLayoutStepMDP,
    new_tensordict,
    own_layout_any_done,
    own_layout_get,
    own_layout_step,
    public_tensordict,
)

__all__ = ["ManiSkillTactileEnv", "episode_seeds"]

logger = logging.getLogger(__name__)


class ManiSkillTactileEnv(EnvBase):
    """A ManiSkill task (ttp_rl's tactile tasks or ManiSkill's own) as a TorchRL env.

    Args:
        env_id: the registered task id, e.g. ``"TactilePlugIn-v1"``.

    Keyword Args:
        obs_mode: ``"state"`` (no rendering) or ``"rgb"`` (adds the camera images).
        control_mode: the ManiSkill controller (default: the task's, else ``"pd_ee_pose"``:
            absolute tcp pose + gripper).
        embodiment: name in :mod:`ttp_rl.spaces.embodiments` (default: the task's, else
            ``"franka_gripper"``).
        instruction: language instruction (default: the task's).
        max_episode_steps: episode length (default: the task's registered one).
        max_nonfinite_actions: consecutive non-finite actions that end the episode.
        physics_guard: what tells a finite simulator state that has blown up (default:
            :class:`~ttp_rl.envs.physics_guard.PhysicsGuard` with its default bounds).
        tactile_projectors: sensor uid -> module mapping its native reading to ``[351]``
            (default: :func:`ttp_rl.envs.sensors.make_projector` of each declared sensor).
        env_kwargs: extra keyword arguments of the ManiSkill task (e.g. ``clearance=1e-3``).
        seed: seeds the episodes until :meth:`set_seed` is called (every episode gets an
            explicit ManiSkill seed: an env built and seeded alike replays the same episodes).
        reconfigure_on_reset: rebuild the scene at every reset (ManiSkill's ``reconfigure``;
            ~0.25 s here, against ~7 ms), so an episode depends on its seed alone. Otherwise
            PhysX keeps float-level state from earlier episodes: the same seed gives the same
            initial state, but trajectories part by ~1e-6 once contact starts.
        image_every: render the cameras at the episode's steps ``0, k, 2k, ...`` only
            (``obs_mode="rgb"``); the frames between repeat the last one, a camera at
            ``control_freq / k``. Rendering dominates a step here (~70 ms for one 64 px camera
            on a 2-core CPU against ~11 ms for the rest): set it to a chunked policy's
            ``replan_interval`` (:func:`~ttp_rl.envs.transforms.chunked_policy` queries at the
            same steps), whose every query then sees a fresh frame: the same inputs as rendering
            every step.
        fast_step: build the step's TensorDicts and run TorchRL's ``step`` / ``step_mdp`` /
            ``any_done`` by this env's own code on tensordict 0.14's internals
            (:mod:`ttp_rl.envs.step_mdp`; the same results, tested against the public path).
            Off by default: TorchRL's and tensordict's public API.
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
        control_mode: str | None = None,
        embodiment: str | None = None,
        instruction: str | None = None,
        max_episode_steps: int | None = None,
        max_nonfinite_actions: int = 3,
        physics_guard: PhysicsGuard | None = None,
        tactile_projectors: dict[str, torch.nn.Module] | None = None,
        env_kwargs: dict | None = None,
        seed: int = 0,
        reconfigure_on_reset: bool = False,
        fast_step: bool = False,
        image_every: int = 1,
        device: torch.device | str = "cpu",
    ) -> None:
        if obs_mode not in ("state", "rgb"):
            raise ValueError(f"obs_mode must be 'state' or 'rgb', got {obs_mode!r}")
        super().__init__(device=device, batch_size=torch.Size([]))
        if int(image_every) < 1:
            raise ValueError(f"image_every must be >= 1, got {image_every!r}")
        self.image_every = int(image_every)
        self.fast_step = bool(fast_step)
        self._new_td = new_tensordict if self.fast_step else public_tensordict
        from ttp_rl.envs.tasks import task_module

        task_module(env_id)  # registers it; ensures Vulkan and the asset settings
        import gymnasium as gym
        from mani_skill.utils.registration import REGISTERED_ENVS

        from ttp_rl.spaces.embodiments import embodiment_id, get_embodiment

        registered = REGISTERED_ENVS.get(env_id)
        spec = getattr(registered.cls, "task_spec", None) if registered is not None else None
        self.task_spec = spec
        control_mode = control_mode or (spec.control_mode if spec else "pd_ee_pose")
        embodiment = embodiment or (spec.embodiment if spec else "franka_gripper")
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
        registered_steps = registered.max_episode_steps if registered is not None else None
        self.max_episode_steps = int(max_episode_steps or registered_steps or 200)
        self.max_nonfinite_actions = int(max_nonfinite_actions)
        self.physics_guard = PhysicsGuard() if physics_guard is None else physics_guard
        self.embodiment = get_embodiment(embodiment)
        self._embodiment_id = embodiment_id(embodiment)
        self._embodiment_tensor = torch.tensor(self._embodiment_id)
        self.robot_io = make_task_io(spec, embodiment=embodiment,
                                     agent_uid=getattr(self.ms_env.agent, "uid", None))
        self.instruction = instruction or (spec.instruction if spec else env_id)
        # one immutable NonTensorData shared by every step's output (building one costs ~0.1 ms)
        self._instruction_data = NonTensorData(
            self.instruction, batch_size=EMPTY, device=self.device
        )
        suite = self.sensors
        specs = () if suite is None else suite.specs
        projectors = dict(tactile_projectors or {})
        if suite is not None:
            from ttp_rl.envs.sensors import make_projector

            for sensor_spec, sensor in zip(specs, suite, strict=True):
                if sensor_spec.uid not in projectors:
                    projectors[sensor_spec.uid] = make_projector(sensor_spec, sensor)
        self.projectors = projectors
        # per sensor: (uid, its projector, its hand's row of the unified touch)
        self._taps = [(sp.uid, projectors[sp.uid], keys.HAND_NAMES.index(sp.hand)) for sp in specs]
        self._shared_hand = len({tap[2] for tap in self._taps}) < len(self._taps)
        self._state_mask = self.embodiment.state_mask()
        sensed = [any(sp.hand == h for sp in specs) for h in keys.HAND_NAMES]
        self._available = self.embodiment.tactile_available() & torch.tensor(sensed)
        self._unified_index = self.embodiment.unified_index().numpy()  # [native_dim]
        space = self.ms_env.single_action_space
        # a two-arm task's action is a dict: agent key -> its controller's action [A_k]; the
        # checks below run on their concatenation [A] (agent order), split again to send
        boxes = dict(space.spaces) if hasattr(space, "spaces") else None
        self.agent_keys: tuple[str, ...] | None = None if boxes is None else tuple(boxes)
        if boxes is not None:
            if self.fast_step:
                raise ValueError(f"{env_id}: fast_step=True serves one-agent tasks; this one has "
                                 f"agents {list(boxes)}")
            self._low, self._high, self._agent_slices = agent_bounds(boxes)
            self._low_np = np.concatenate([v.numpy() for v in self._low.values()])  # [A]
            self._high_np = np.concatenate([v.numpy() for v in self._high.values()])
        else:
            self._low = torch.as_tensor(space.low, dtype=torch.float32)
            self._high = torch.as_tensor(space.high, dtype=torch.float32)
            self._low_np, self._high_np = self._low.numpy(), self._high.numpy()  # [A] each
        self._low_list, self._high_list = self._low_np.tolist(), self._high_np.tolist()
        self._unbatched_info = unbatched_info(self.ms_env, obs_mode)  # ms_env.evaluate_unbatched
        self._ep = Episode()
        self._seed: int | None = None
        self._rng = np.random.default_rng(int(seed))
        self.reconfigure_on_reset = bool(reconfigure_on_reset)
        self._make_specs()

    @property
    def sensors(self):
        """The task's :class:`~ttp_rl.envs.sensors.TactileSensors` (rebuilt by ManiSkill when
        the scene is reconfigured), or None for a task without touch."""
        return getattr(self.ms_env, "tactile_sensors", None)

    # -- specs -----------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        td = self._reset(None)
        # each reading's bounds: [0, saturation], or [-saturation, saturation] for a signed one
        ranges = {s.uid: (-float(s.saturation) if getattr(s, "signed", False) else 0.0,
                          float(s.saturation)) for s in (self.sensors or ())}
        specs = output_specs(td, self.obs_mode, ranges, self.instruction, self._low, self._high)
        self.observation_spec, action, self.reward_spec, self.done_spec = specs
        if self.agent_keys is None:
            self.action_spec = action  # "action": [A]
        else:  # ("action", agent key): [A_k] each
            self.full_action_spec = Composite({keys.ACTION_KEY: action})

    # -- observation -------------------------------------------------------------------------------
    def native_state(self) -> torch.Tensor:
        """The embodiment's native state ``[native_dim]`` (float32; its layout is the
        embodiment's, e.g. ``franka_gripper``: arm joints, tcp pose in the robot root frame
        (position, axis-angle), gripper opening in [0, 1])."""
        return torch.tensor(self.robot_io.native_list(), dtype=torch.float32)  # [native_dim]

    def _observe(self, info: dict, sane: bool = True) -> tuple[TensorDictBase, bool]:
        """The ``"observation"`` entries and whether the simulator state is finite (and
        ``sane``: else the state and the sensors' readings repeat the last ones).

        Built in numpy and wrapped once per entry: torch's per-call cost dominates on these
        small tensors. The unified state equals ``embodiment.to_unified`` of the float32 native
        vector.
        """
        ep = self._ep
        vec = self.robot_io.native_list()  # [native_dim] Python floats
        finite = sane and all(map(math.isfinite, vec))
        if finite:
            state_np = np.zeros(keys.ACTION_DIM, np.float32)
            state_np[self._unified_index] = vec  # [200], unused dims exactly zero
            state = torch.from_numpy(state_np)
        else:
            state = ep.last_state
        obs = {STATE: state, STATE_MASK: self._state_mask, AVAILABLE: self._available}
        tactile = np.zeros((keys.NUM_HANDS, keys.NUM_TAXELS), np.float32)  # [hands, 351]
        if self._taps:
            native = {}
            for sensor, (uid, projector, hand) in zip(self.sensors, self._taps, strict=True):
                field_np = sensor.field_np[0]  # the sensor's reading, the memory of field[0]
                # one reduction for both checks where it decides them: a finite sum has no NaN /
                # inf terms, and a non-zero one has a non-zero term (else checked entry by entry)
                total = float(np.add.reduce(field_np, axis=None))
                if sane and (math.isfinite(total) or all_finite(field_np)):
                    field = torch.from_numpy(field_np)  # = sensor.field[0]
                else:
                    finite, total = False, math.nan
                    field = ep.last_fields[uid]
                    field_np = field.numpy()
                loaded = total != 0.0 and math.isfinite(total)
                if loaded or any_true(field_np, axis=None):
                    proj = projector(field)  # [351]
                    if not proj.is_cpu or proj.requires_grad:
                        proj = proj.detach().cpu()
                    if self._shared_hand:
                        np.maximum(tactile[hand], proj.numpy(), out=tactile[hand])
                    else:
                        tactile[hand] = proj.numpy()
                native[uid] = field
                ep.last_fields[uid] = field
            obs[NATIVE] = self._new_td(native, EMPTY, self.device)
        obs[TACTILE] = torch.from_numpy(tactile)
        if self.obs_mode == "rgb":
            if ep.last_image is None or int(ep.elapsed_np[0]) % self.image_every == 0:
                data = self.ms_env.get_obs(info)["sensor_data"]
                imgs = [cam["rgb"][0].permute(2, 0, 1) for cam in data.values()]  # [3, H, W]
                ep.last_image = torch.stack(imgs)  # [V, 3, H, W]
            obs[IMAGE] = ep.last_image
        ep.last_state = state
        return self._new_td(obs, EMPTY, self.device), finite

    def _pack(self, obs, info_out: dict, reward, done, terminated, truncated):
        """The step's / reset's output TensorDict (``info_out``: the task's entries and the fault
        flags).

        Built with :func:`new_tensordict` (``TensorDict._new_unsafe``'s result): every entry is
        made here with the specs' shapes and dtypes (see :meth:`_make_specs`), so the per-entry
        checks are skipped. Each flag is its own new tensor (from a numpy scalar: cheaper than
        ``torch.tensor``).
        """
        device = self.device
        source = {
            OBS: obs,
            keys.INSTRUCTION_KEY: self._instruction_data,  # immutable, shared by every step
            keys.EMBODIMENT_KEY: self._embodiment_tensor,
            keys.ENV_INFO_KEY: self._new_td(info_out, EMPTY, device),
            "done": torch.from_numpy(np.array([done])),  # [1] bool
            "terminated": torch.from_numpy(np.array([terminated])),
            "truncated": torch.from_numpy(np.array([truncated])),
        }
        if reward is not None:
            source["reward"] = torch.from_numpy(np.array([reward], np.float32))  # [1]
        return self._new_td(source, EMPTY, device)

    # -- EnvBase -----------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        # every episode gets an explicit seed from the env's own generator (episode_seeds):
        # ManiSkill would otherwise draw an unseeded episode from torch's global RNG
        if self._seed is not None:
            seed, self._seed = self._seed, None
        else:
            seed = next_episode_seed(self._rng)
        ep = self._ep
        # after a physics blow-up, rebuild the scene rather than trust PhysX's state
        options = {"reconfigure": True} if ep.unstable or self.reconfigure_on_reset else None
        _, info = self.ms_env.reset(seed=seed, options=options)
        ep.bind(self.ms_env)
        self.robot_io.bind(self.ms_env)
        self.physics_guard.bind(self.ms_env)
        ep.unstable, ep.clip_count, ep.nonfinite_run, ep.last_fields = False, 0, 0, {}
        ep.last_image = None
        obs, _ = self._observe(info)
        info_out = fault_flags(False, 0, False, False, into=split_info(info)[0])
        ep.last_info = info_out
        return self._pack(obs, info_out, None, False, False, False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = (own_layout_get(tensordict, keys.ACTION_KEY) if self.fast_step
                  else tensordict.get(keys.ACTION_KEY))
        if self.agent_keys is not None:  # [A]: the agents' actions, concatenated
            action = joint_action(action, self.agent_keys, self.env_id)
        if action.dtype is not torch.float32 or not action.is_cpu:
            action = action.to("cpu", torch.float32)
        u, ep = self.ms_env, self._ep
        a = action.numpy()  # [A], shares memory with action
        vals = a.tolist()  # the checks in Python floats: cheaper than numpy's on [A]
        nonfinite = not all(map(math.isfinite, vals))
        clipped = False
        if nonfinite:
            ep.nonfinite_run += 1
            logger.warning(
                "%s: non-finite action %s at step %d not sent; the robot holds",
                self.env_id,
                action.tolist(),
                int(ep.elapsed_np[0]),
            )
            u._step_action(None)  # advance time with the previous drive targets
        else:
            ep.nonfinite_run = 0
            if any(map(operator.lt, vals, self._low_list)) or any(
                map(operator.gt, vals, self._high_list)
            ):
                clipped = True
                ep.clip_count += 1
                a = np.minimum(np.maximum(a, self._low_np), self._high_np)  # a new array
            if self.agent_keys is None:
                u._step_action(torch.from_numpy(a[None]))  # [1, A] = action[None]
            else:  # agent key -> [1, A_k]
                u._step_action({k: torch.from_numpy(a[None, s]) for k, s in self._agent_slices})
        elapsed = int(ep.elapsed_np[0]) + 1
        ep.elapsed_np[0] = elapsed  # u._elapsed_steps += 1, in place
        runaway = self.physics_guard.fault()  # None, or what has blown up though finite
        if self._unbatched_info:  # the task's info without the env batch
            info_out, info_finite = u.evaluate_unbatched()
            info = info_out
            obs, finite = self._observe(None, runaway is None)
        else:
            info = u.get_info()
            obs, finite = self._observe(info, runaway is None)
            info_out, info_finite = split_info(info)
        finite = finite and info_finite
        ep.unstable = not finite
        if finite:
            ep.last_info = info_out
            success = bool(info["success"]) if "success" in info else False  # one-value tensors
            fail = bool(info["fail"]) if "fail" in info else False
        else:  # the last sane step's entries (its fault flags are rewritten below)
            info_out, success, fail = dict(ep.last_info), False, False
            logger.warning("%s: the simulator blew up at step %d (%s); truncating", self.env_id,
                           elapsed, runaway or "a non-finite reading")
        terminated = success or fail
        truncated = (
            not finite
            or elapsed >= self.max_episode_steps
            or ep.nonfinite_run >= self.max_nonfinite_actions
        )
        fault_flags(clipped, ep.clip_count, nonfinite, not finite, into=info_out)
        done = terminated or truncated
        return self._pack(obs, info_out, float(success), done, terminated, truncated)

    def step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """TorchRL's ``EnvBase.step`` (with ``fast_step``: its common case done directly,
        :func:`own_layout_step`)."""
        out = own_layout_step(self, tensordict) if self.fast_step else None
        return super().step(tensordict) if out is None else out

    def any_done(self, tensordict: TensorDictBase) -> bool:
        """TorchRL's ``any_done`` (with ``fast_step``: this env's flag read directly,
        :func:`own_layout_any_done`)."""
        out = own_layout_any_done(tensordict) if self.fast_step else None
        return super().any_done(tensordict) if out is None else out

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        """TorchRL's post-``_step`` completion, which finds nothing to do here: :meth:`_step`
        writes the reward ``[1]`` and all three done flags ``[1]`` with the specs' shapes and
        dtypes. TorchRL's own runs when ``run_type_checks`` is set."""
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    @property
    def _step_mdp(self):
        """TorchRL's ``step_mdp`` for this env (with ``fast_step``: :class:`OwnLayoutStepMDP`,
        cached as TorchRL caches its own while the specs are locked)."""
        if not self.fast_step:
            return super()._step_mdp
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
