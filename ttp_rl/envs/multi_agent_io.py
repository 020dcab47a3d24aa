"""Two arms (ManiSkill's multi-agent tasks) behind one embodiment's native vector.

A two-arm task declares its robots in order (``TaskSpec.robots``, ManiSkill's tuple
``robot_uids``), each with its ``side`` of the embodiment (e.g. ``realman_dual_inspire``: the
right arm's fields ``right_*``, the left arm's ``left_*``). :class:`MultiAgentIO` holds one
:class:`~ttp_rl.envs.robot_io.RobotIO` per agent (keyed by ManiSkill's ``agents_dict`` key,
``"{uid}-{i}"``) and checks that together they read every native dim exactly once. The
controller action is then a dict with one entry per agent (ManiSkill's multi-agent action; the
env's action spec a ``Composite`` of them, :class:`~ttp_rl.envs.env.ManiSkillTactileEnv`);
:class:`~ttp_rl.envs.transforms.UnifiedActionTransform` maps the unified 200-dim action to it.

:func:`make_task_io` builds the IO of a task's declaration: a plain ``RobotIO`` for one robot,
a ``MultiAgentIO`` for two.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from tensordict import TensorDictBase

from ttp_rl.envs.robot_io import RobotIO, make_robot_io

__all__ = ["MultiAgentIO", "agent_bounds", "joint_action", "make_task_io"]


class MultiAgentIO:
    """One embodiment's native vector over several ManiSkill agents.

    Args:
        ios: agent key -> that agent's :class:`~ttp_rl.envs.robot_io.RobotIO` (all on the same
            embodiment, distinct sides), in ManiSkill's agent order.

    Raises:
        ValueError: the agents' fields overlap or leave native dims unread (named).
    """

    eef = False

    def __init__(self, ios: Mapping[str, RobotIO]) -> None:
        if len(ios) < 2:
            raise ValueError(f"MultiAgentIO needs at least two agents, got {list(ios)}")
        self.ios = dict(ios)
        embs = {io.emb.name for io in self.ios.values()}
        if len(embs) != 1:
            raise ValueError(f"the agents' IOs are on different embodiments: {sorted(embs)}")
        first = next(iter(self.ios.values()))
        self.emb, self.native_dim = first.emb, first.native_dim
        self.agents = tuple(self.ios)
        self.eef = all(io.eef for io in self.ios.values())
        #: agent key -> the native dims its native_list fills, in its order
        self.index: dict[str, list[int]] = {}
        owner: dict[int, str] = {}
        dims = range(self.native_dim)
        for key, io in self.ios.items():
            idx = [i for name in io.native_fields() for i in dims[io.field(name)]]
            for i in idx:
                if i in owner:
                    raise ValueError(f"{self.emb.name}: native dim {i} is read by both agent "
                                     f"{owner[i]!r} and {key!r}")
                owner[i] = key
            self.index[key] = idx
        unread = [i for i in dims if i not in owner]
        if unread:
            fields = sorted({f.field for f in self.emb.fields
                             if any(i in unread for i in dims[self.emb.field_slice(f.field)])})
            raise ValueError(f"{self.emb.name}: no agent reads native dims {unread} (fields "
                             f"{fields}); agents: { {k: io.side for k, io in self.ios.items()} }")
        order = [i for idx in self.index.values() for i in idx]
        self._in_order = order == list(dims)  # native_list is then a concatenation

    @property
    def sides(self) -> dict[str, str]:
        """Agent key -> its side of the embodiment."""
        return {key: io.side for key, io in self.ios.items()}

    def check(self, agent_uid: str | None = None, control_mode: str | None = None) -> None:
        """Every agent's :meth:`RobotIO.check` (``agent_uid`` is ignored: each knows its own)."""
        for io in self.ios.values():
            io.check(None, control_mode)

    def bind(self, ms_env) -> None:
        """Every agent's :meth:`RobotIO.bind` (after each reset)."""
        for io in self.ios.values():
            io.bind(ms_env)

    def native_list(self) -> list[float]:
        """The native state, ``native_dim`` Python floats."""
        if self._in_order:
            return [v for io in self.ios.values() for v in io.native_list()]
        out = [0.0] * self.native_dim
        for key, io in self.ios.items():
            for i, v in zip(self.index[key], io.native_list(), strict=True):
                out[i] = v
        return out

    def to_controller(self, native: torch.Tensor, *, control_mode: str,
                      rotation: Mapping[str, torch.Tensor] | None = None
                      ) -> dict[str, torch.Tensor]:
        """Native vector ``[*B, native_dim]`` -> ``{agent key: controller action [*B, A_k]}``.

        ``rotation``: side -> that arm's tcp rotation matrix ``[*B, 3, 3]`` (see
        :meth:`RobotIO.to_controller`)."""
        rotation = rotation or {}
        return {key: io.to_controller(native, control_mode=control_mode,
                                      rotation=rotation.get(io.side))
                for key, io in self.ios.items()}

    def from_controller(self, action: Mapping[str, torch.Tensor], state: torch.Tensor, *,
                        control_mode: str) -> torch.Tensor:
        """``{agent key: controller action [*B, A_k]}`` -> native vector ``[*B, native_dim]``
        (the dims no controller sets from ``state``).

        Raises:
            KeyError: the dict misses an agent, or names one the task does not have.
        """
        missing = [k for k in self.agents if k not in action]
        extra = [k for k in action if k not in self.ios]
        if missing or extra:
            what = f"has no entry for agent(s) {missing}" if missing else f"names {extra}"
            raise KeyError(f"{self.emb.name}: the dict action {what}; a two-arm task's action "
                           f"has one entry per agent: {list(self.agents)}")
        out = state
        for key, io in self.ios.items():
            out = io.from_controller(action[key], out, control_mode=control_mode)
        return out  # [*B, native_dim]


def make_task_io(spec, *, embodiment: str | None = None, control_mode: str | None = None,
                 agent_uid: str | None = None):
    """The IO of a task declaration (:class:`~ttp_rl.envs.task_spec.TaskSpec`, or ``None`` for
    a ManiSkill task without one: then ``embodiment`` on its agent ``agent_uid``).

    One robot: its :class:`~ttp_rl.envs.robot_io.RobotIO`; two or more: a
    :class:`MultiAgentIO` over ManiSkill's ``agents_dict`` keys (:attr:`TaskSpec.agent_keys`).
    ``embodiment`` overrides the declaration's."""
    if spec is None:
        return make_robot_io(embodiment or "franka_gripper", agent_uid, control_mode)
    embodiment = embodiment or spec.embodiment
    if len(spec.robots) == 1:
        (robot,) = spec.robots
        return make_robot_io(embodiment, agent_uid or robot.uid, control_mode, io=robot.io,
                             side=robot.side)
    ios = {key: make_robot_io(embodiment, robot.uid, control_mode, io=robot.io,
                              side=robot.side, agent_key=key)
           for key, robot in zip(spec.agent_keys, spec.robots, strict=True)}
    return MultiAgentIO(ios)


def agent_bounds(boxes: Mapping) -> tuple[dict, dict, list[tuple[str, slice]]]:
    """A two-arm task's controller bounds from its action space's boxes (agent key -> gymnasium
    ``Box``): agent key -> low / high ``[A_k]`` (float32 tensors), and each agent's
    ``(key, slice)`` of the agents' concatenated action ``[A]`` (agent order)."""
    low = {k: torch.as_tensor(b.low, dtype=torch.float32) for k, b in boxes.items()}
    high = {k: torch.as_tensor(b.high, dtype=torch.float32) for k, b in boxes.items()}
    bounds = np.cumsum([0] + [int(np.prod(b.shape)) for b in boxes.values()])
    slices = [(k, slice(int(a), int(b))) for k, a, b in zip(boxes, bounds[:-1], bounds[1:])]
    return low, high, slices


def joint_action(action, agent_keys: tuple[str, ...], env_id: str) -> torch.Tensor:
    """A two-arm task's dict action (a TensorDict: agent key -> ``[A_k]``) -> ``[A]``; a
    missing agent or a plain tensor raise ``KeyError`` / ``TypeError`` naming them."""
    if not isinstance(action, TensorDictBase):
        raise TypeError(f"{env_id}: the action of a two-arm task is a dict with one entry per "
                        f"agent {list(agent_keys)}, got a {type(action).__name__}")
    missing = [k for k in agent_keys if k not in action.keys()]
    if missing:
        raise KeyError(f"{env_id}: the dict action has no entry for agent(s) {missing}; "
                       f"agents: {list(agent_keys)}")
    return torch.cat([action.get(k).reshape(-1) for k in agent_keys])  # [A]
