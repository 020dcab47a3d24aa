"""TorchRL transforms for ttp_rl's envs: unified actions, strided tactile history, action chunks.

- :class:`UnifiedActionTransform`: the policy writes the unified 200-dim action; the transform
  reads it back through the embodiment's adapter and converts it to the ManiSkill controller's
  native action (``pd_ee_pose``: tcp position + XYZ Euler angles + gripper; ``pd_joint_pos``: 7
  joints + gripper). With ``eef_reference=True`` (the default of :func:`make_tactile_env`) the
  eef rotation of the unified state and action is expressed relative to
  :data:`EEF_REFERENCE_ROTATION` (the gripper-down pose), see :func:`eef_rotation_to_reference`.
- :class:`TactileHistoryTransform`: the strided history ``[o_{t-d(L-1)}, ..., o_t]`` of the
  unified touch, online, with the same convention as :func:`ttp_rl.spaces.history.
  strided_history` (entries before the episode start repeat its first frame and are flagged).
- :func:`chunked_policy`: executes predicted action chunks ``("vla_action", "chunk")
  [*B, K, 200]`` one step at a time with TorchRL's :class:`~torchrl.modules.
  MultiStepActorWrapper` (open loop, or receding horizon with ``replan_interval``).
- :func:`make_tactile_env`: a :class:`ManiSkillTactileEnv` with these transforms (and
  :class:`~torchrl.envs.InitTracker`), from explicit keyword arguments.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Compose, InitTracker, Transform, TransformedEnv

from ttp_rl import keys
from ttp_rl.envs.robot_io import GRIPPER_Q_MAX, GRIPPER_Q_MIN, make_robot_io

__all__ = [
    "EEF_REFERENCE_ROTATION",
    "eef_rotation_to_reference",
    "eef_rotation_from_reference",
    "GRIPPER_Q_MIN",
    "GRIPPER_Q_MAX",
    "unified_to_native_action",
    "native_to_unified_action",
    "UnifiedActionTransform",
    "TactileHistoryTransform",
    "chunked_policy",
    "make_tactile_env",
]

#: float ``[3, 3]``: the reference orientation R_ref of the unified eef rotation, the panda's
#: gripper-down tcp pose in the robot root frame (a rotation by pi about the root's x axis; the
#: native axis-angle there is ``(pi, 0, 0)``). Near it, the raw axis-angle has norm ~pi and flips
#: sign between steps (a 2 pi jump); relative to it the nominal rotation is ~0 and continuous.
EEF_REFERENCE_ROTATION = torch.diag(torch.tensor([1.0, -1.0, -1.0]))


def eef_rotation_to_reference(axis_angle: torch.Tensor) -> torch.Tensor:
    """Root-frame eef axis-angle ``[*B, 3]`` -> axis-angle of ``R_ref^T R`` ``[*B, 3]``.

    The rotation relative to :data:`EEF_REFERENCE_ROTATION` (in the reference's own frame), so
    the gripper-down pose is ``0``. ttp_rl's own convention for arm grippers (the paper leaves
    the rotation parameterisation of the eef slots open); inverse:
    :func:`eef_rotation_from_reference`.

    >>> import math, torch
    >>> eef_rotation_to_reference(torch.tensor([[math.pi, 0.0, 0.0]])).abs().max() < 1e-6
    tensor(True)
    """
    rc = _rc()
    ref = EEF_REFERENCE_ROTATION.to(axis_angle)
    rel = ref.transpose(-1, -2) @ rc.axis_angle_to_matrix(axis_angle)  # [*B, 3, 3]
    return rc.matrix_to_axis_angle(rel)


def eef_rotation_from_reference(relative: torch.Tensor) -> torch.Tensor:
    """Axis-angle relative to :data:`EEF_REFERENCE_ROTATION` ``[*B, 3]`` -> root-frame
    axis-angle ``[*B, 3]`` (of ``R_ref exp(relative)``)."""
    rc = _rc()
    return rc.matrix_to_axis_angle(_from_reference_matrix(relative))


def _from_reference_matrix(relative: torch.Tensor) -> torch.Tensor:
    rc = _rc()
    return EEF_REFERENCE_ROTATION.to(relative) @ rc.axis_angle_to_matrix(relative)  # [*B, 3, 3]


def _rc():
    from ttp_rl.envs.vulkan import import_sapien

    import_sapien()
    from mani_skill.utils.geometry import rotation_conversions

    return rotation_conversions


def unified_to_native_action(native14: torch.Tensor, *, control_mode: str) -> torch.Tensor:
    """``franka_gripper`` native vector ``[*B, 14]`` -> panda controller action
    (:meth:`ttp_rl.envs.robot_io.PandaGripperIO.to_controller`)."""
    return make_robot_io("franka_gripper", control_mode=control_mode).to_controller(
        native14, control_mode=control_mode)


def native_to_unified_action(
    action: torch.Tensor, state14: torch.Tensor, *, control_mode: str
) -> torch.Tensor:
    """Panda controller action -> ``franka_gripper`` native vector ``[*B, 14]``
    (:meth:`ttp_rl.envs.robot_io.PandaGripperIO.from_controller`)."""
    return make_robot_io("franka_gripper", control_mode=control_mode).from_controller(
        action, state14, control_mode=control_mode)


class UnifiedActionTransform(Transform):
    """The policy acts in the unified 200-dim space; the env receives its native action.

    The action spec seen by the policy becomes ``Unbounded([*B, 200])``; on the way in
    (``inv``), ``embodiment.from_unified(strict=False, validate=False)`` reads the native vector
    (unused unified dims are ignored: they are a policy's free outputs), and the embodiment's
    :class:`~ttp_rl.envs.robot_io.RobotIO` converts it to the controller's action (e.g. the
    panda's ``pd_ee_pose``: tcp position + XYZ Euler angles + gripper). Non-finite values pass
    through unchanged so that the env flags them (it never sends them to the simulator).

    With ``eef_reference`` the unified eef rotation slots (``eef_rotation``, and
    ``left_eef_rotation`` for a second arm) of the observed state ``("observation", "state")``
    ``[*B, 200]`` (forward) and of the action (inverse) are relative to
    :data:`EEF_REFERENCE_ROTATION`: the state is mapped by :func:`eef_rotation_to_reference`,
    the action's rotation is composed back (``R = R_ref exp(a)``) and handed to the controller
    conversion as a matrix, so the round trip to the native ``pd_ee_pose`` action is exact.

    For a two-arm task (the env's :class:`~ttp_rl.envs.multi_agent_io.MultiAgentIO`) the action
    handed to the env is a dict, one controller action per agent (a TensorDict under
    ``"action"``), while the policy's stays the unified ``[*B, 200]``.

    Keyword Args:
        embodiment: registry name (``"franka_gripper"``).
        control_mode: the env's controller.
        eef_reference: express the eef rotation relative to the gripper-down reference.
        agent: the ManiSkill agent uid (checked against the embodiment's RobotIO; ``None``: not
            checked).
        robot_io: the env's IO (``env.robot_io``: a RobotIO or MultiAgentIO), used instead of
            building one from ``embodiment`` / ``agent``.
    """

    def __init__(self, *, embodiment: str = "franka_gripper", control_mode: str = "pd_ee_pose",
                 eef_reference: bool = False, agent: str | None = None, robot_io=None):
        in_keys = [keys.STATE_KEY] if eef_reference else []
        super().__init__(in_keys=in_keys, out_keys=list(in_keys),
                         in_keys_inv=[keys.ACTION_KEY], out_keys_inv=[keys.ACTION_KEY])
        from ttp_rl.spaces.action import slot

        if robot_io is None:
            robot_io = make_robot_io(embodiment, agent, control_mode)
        else:
            robot_io.check(None, control_mode)
        self.robot_io = robot_io
        self.embodiment = self.robot_io.emb
        self.control_mode = control_mode
        self.eef_reference = bool(eef_reference)
        self._multi = hasattr(robot_io, "ios")
        ios = list(robot_io.ios.values()) if self._multi else [robot_io]
        mask = self.embodiment.state_mask()
        #: per arm: (side, its unified rotation slot, its native rotation field's slice)
        self._rots = []
        if self.eef_reference:
            for io in ios:
                rot = slot("eef_rotation" if io.side == "right" else "left_eef_rotation")
                if not (io.eef and mask[rot].all()):
                    raise ValueError(f"eef_reference=True needs an eef rotation slot on every "
                                     f"arm; the {io.side} arm of {self.embodiment.name!r} has "
                                     f"none")
                self._rots.append((io.side, rot, self.embodiment.field_slice(
                    io.eef_rotation_field)))

    def _apply_transform(self, state: torch.Tensor) -> torch.Tensor:
        out = state.clone()  # [*B, 200]
        for _, rot, _ in self._rots:
            out[..., rot] = eef_rotation_to_reference(state[..., rot])
        return out

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset) if self.eef_reference else tensordict_reset

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        native = self.embodiment.from_unified(action, strict=False, validate=False)  # [*B, D]
        rotation = None
        if self.eef_reference and self.control_mode == "pd_ee_pose":
            # (pd_joint_pos does not execute the eef dims: nothing to map back)
            rotation = {side: _from_reference_matrix(native[..., rot])  # [*B, 3, 3]
                        for side, _, rot in self._rots}
            if not self._multi:
                (rotation,) = rotation.values()
        out = self.robot_io.to_controller(native, control_mode=self.control_mode,
                                          rotation=rotation)
        if self._multi:  # agent key -> [*B, A_k]
            return TensorDict(out, batch_size=action.shape[:-1])
        return out

    def transform_action_spec(self, action_spec):
        return Unbounded((*action_spec.shape[:-1], keys.ACTION_DIM), device=action_spec.device)

    def transform_input_spec(self, input_spec):
        input_spec = input_spec.clone()
        full = input_spec["full_action_spec"]
        full[keys.ACTION_KEY] = self.transform_action_spec(full[keys.ACTION_KEY])
        return input_spec

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        return observation_spec


class TactileHistoryTransform(Transform):
    """Appends the strided tactile history to every observation.

    Writes ``("observation", "tactile_history")`` float ``[*B, L, hands, 351]`` (oldest first,
    the last entry is the current reading) and ``("observation", "tactile_history_is_pad")``
    bool ``[*B, L]`` (True for entries before the episode start, which repeat its first frame),
    the convention of :func:`ttp_rl.spaces.history.strided_history`.

    Keyword Args:
        length: ``L`` (4 in the paper).
        stride: ``d`` in env steps (8 in the paper).
    """

    def __init__(self, *, length: int = 4, stride: int = 8) -> None:
        if length < 1 or stride < 1:
            raise ValueError(f"length and stride must be >= 1, got {length!r}, {stride!r}")
        super().__init__(
            in_keys=[keys.TACTILE_KEY],
            out_keys=[keys.TACTILE_HISTORY_KEY, keys.TACTILE_HISTORY_IS_PAD_KEY],
        )
        self.length, self.stride = int(length), int(stride)
        self.span = (self.length - 1) * self.stride + 1
        self._buffer: torch.Tensor | None = None  # [*B, span, hands, 351], newest last
        self._count: torch.Tensor | None = None  # long [*B]: frames seen this episode

    def _emit(self, td: TensorDictBase) -> TensorDictBase:
        idx = torch.arange(self.length) * self.stride  # [L] offsets into the buffer
        history = self._buffer[..., idx, :, :]  # [*B, L, hands, 351]
        age = (self.length - 1 - torch.arange(self.length)) * self.stride  # [L] steps back
        is_pad = age > (self._count.unsqueeze(-1) - 1)  # [*B, L]
        td.set(keys.TACTILE_HISTORY_KEY, history.clone())
        td.set(keys.TACTILE_HISTORY_IS_PAD_KEY, is_pad)
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        obs = tensordict_reset.get(keys.TACTILE_KEY)  # [*B, hands, 351]
        fresh = obs.unsqueeze(-3).expand(*obs.shape[:-2], self.span, *obs.shape[-2:]).clone()
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        if self._buffer is None or reset is None or self._buffer.shape != fresh.shape:
            self._buffer = fresh
            self._count = torch.ones(obs.shape[:-2], dtype=torch.long)
        else:
            mask = reset.reshape(obs.shape[:-2])
            self._buffer[mask] = fresh[mask]
            self._count[mask] = 1
        return self._emit(tensordict_reset)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        obs = next_tensordict.get(keys.TACTILE_KEY)
        if self._buffer is None:
            raise RuntimeError("TactileHistoryTransform: step before reset")
        self._buffer = torch.cat([self._buffer[..., 1:, :, :], obs.unsqueeze(-3)], dim=-3)
        self._count = self._count + 1
        return self._emit(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = observation_spec[keys.TACTILE_KEY]
        lead = spec.shape[:-2]
        observation_spec[keys.TACTILE_HISTORY_KEY] = Bounded(
            0.0, 1.0, (*lead, self.length, *spec.shape[-2:]), device=spec.device
        )
        observation_spec[keys.TACTILE_HISTORY_IS_PAD_KEY] = Bounded(
            0, 1, (*lead, self.length), dtype=torch.bool, device=spec.device
        )
        return observation_spec


def chunked_policy(actor, *, n_steps: int, replan_interval: int | None = None):
    """Execute an actor's action chunks one step at a time (TorchRL's MultiStepActorWrapper).

    Args:
        actor: a TensorDict module writing ``("vla_action", "chunk")`` ``[*B, K, 200]``.

    Keyword Args:
        n_steps: ``K``, the chunk length.
        replan_interval: re-query the actor after this many steps (``None``: open loop, the
            whole chunk is executed).

    The env must carry :class:`~torchrl.envs.InitTracker` (``make_tactile_env`` adds it).
    """
    from torchrl.modules import MultiStepActorWrapper

    return _BatchedCall(
        MultiStepActorWrapper(
            actor,
            n_steps=n_steps,
            action_keys=[keys.ACTION_KEY],
            chunk_keys=[keys.ACTION_CHUNK_KEY],
            replan_interval=replan_interval,
        )
    )


class _BatchedCall(TensorDictModuleBase):
    """Calls ``module`` on a batch of one when the env is unbatched (``batch_size == []``).

    MultiStepActorWrapper gives an unbatched tensordict's chunk a leading batch dim of 1 (from
    the ``[1]``-shaped ``is_init`` flag) and then emits a ``[1, 200]`` action; calling it on
    ``td.unsqueeze(0)`` and squeezing back keeps the env's action ``[200]``.
    """

    def __init__(self, module) -> None:
        super().__init__()
        self.module = module
        self.in_keys, self.out_keys = module.in_keys, module.out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims:
            return self.module(tensordict)
        out = self.module(tensordict.unsqueeze(0)).squeeze(0)
        return tensordict.update(out)


def make_tactile_env(
    env_id: str = "TactilePlugIn-v1",
    *,
    unified_action: bool = True,
    history_length: int = 4,
    history_stride: int = 8,
    eef_reference: bool | None = None,
    **env_kwargs,
) -> TransformedEnv:
    """``ManiSkillTactileEnv(env_id, **env_kwargs)`` with InitTracker, the unified action map
    (``unified_action=True``; its eef rotation relative to the gripper-down reference with
    ``eef_reference``, by default wherever the robot has a tcp pose, see
    :class:`UnifiedActionTransform`) and the tactile history
    (``history_length > 0``)."""
    from ttp_rl.envs.env import ManiSkillTactileEnv

    env = ManiSkillTactileEnv(env_id, **env_kwargs)
    if eef_reference is None:  # wherever the robot has a tcp pose
        eef_reference = env.robot_io.eef
    transforms = [InitTracker()]
    if unified_action:
        transforms.append(
            UnifiedActionTransform(embodiment=env.embodiment.name, control_mode=env.control_mode,
                                   eef_reference=eef_reference, robot_io=env.robot_io)
        )
    if history_length > 0:
        transforms.append(TactileHistoryTransform(length=history_length, stride=history_stride))
    return TransformedEnv(env, Compose(*transforms))
