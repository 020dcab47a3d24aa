"""How a simulated robot's state and commands meet its embodiment's native vector.

A :class:`RobotIO` reads the native state of an embodiment (:mod:`ttp_rl.spaces.embodiments`)
from a ManiSkill agent, and turns a native vector (the unified action read back through the
embodiment's adapter) into that agent's controller action. The env
(:class:`~ttp_rl.envs.env.ManiSkillTactileEnv`) and
:class:`~ttp_rl.envs.transforms.UnifiedActionTransform` use it and hold no robot constants. Every
native slice is taken by field name (:meth:`~ttp_rl.spaces.adapter.Embodiment.field_slice`).

Built in (:data:`ROBOT_IO`, keyed by embodiment name):

====================  =====================  ===============================================
embodiment            ManiSkill agent(s)     native vector
====================  =====================  ===============================================
``franka_gripper``    ``panda``,             7 joints, tcp pose (root frame: position,
                      ``panda_wristcam``     axis-angle), gripper opening in [0, 1]
``franka_inspire``    ``panda_inspire_right``  7 joints, tcp pose, the Inspire hand's 6 driven
                                             joints (rad, :data:`INSPIRE_DOF_NAMES` order)
====================  =====================  ===============================================

:class:`JointPositionIO` serves any other agent whose embodiment is its joint positions
(``pd_joint_pos``): a new robot needs an embodiment and, at most, a subclass here.

The per-step read (:meth:`RobotIO.native_list`) works on SAPIEN's C++ objects and Python floats:
torch's per-call cost dominates on these small vectors.
"""

from __future__ import annotations

import abc
import math

import torch

__all__ = [
    "RobotIO",
    "PandaGripperIO",
    "PandaInspireIO",
    "JointPositionIO",
    "ROBOT_IO",
    "make_robot_io",
    "axis_angle",
]

FINGER_MAX = 0.04  # panda finger joint range [0, 0.04] m -> gripper opening [0, 1]
#: the panda gripper controller's normalised range [-1, 1] spans these finger targets (m)
GRIPPER_Q_MIN, GRIPPER_Q_MAX = -0.01, 0.04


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


def _rc():
    from ttp_rl.envs.vulkan import import_sapien

    import_sapien()
    from mani_skill.utils.geometry import rotation_conversions

    return rotation_conversions


class RobotIO(abc.ABC):
    """The native vector of one embodiment on one ManiSkill agent (subclass per robot).

    Keyword Args:
        embodiment: the registered embodiment's name.
        side: which arm of the embodiment this robot is (``"right"``, or ``"left"`` in a two-arm
            embodiment): its fields are the ``{side}_...`` ones (e.g. ``left_arm_joints``).
        agent_key: its key in ManiSkill's multi-agent ``agents_dict`` (``"panda-1"``) in a
            two-arm task (:class:`~ttp_rl.envs.multi_agent_io.MultiAgentIO`); ``None``: the
            env's only agent.

    Class attributes: ``embodiment`` (default name), ``agents`` (ManiSkill agent uids it serves;
    empty: any), ``control_modes`` (controllers :meth:`to_controller` supports), ``eef``
    (whether the native vector has a root-frame tcp pose: fields ``{side}_eef_position`` /
    ``{side}_eef_rotation``).

    :meth:`to_controller` and :meth:`from_controller` read and write the embodiment's whole
    native vector (this robot's fields of it); :meth:`native_list` gives this robot's fields'
    values in :meth:`native_fields` order.
    """

    embodiment: str = ""
    agents: tuple[str, ...] = ()
    control_modes: tuple[str, ...] = ("pd_joint_pos",)
    eef: bool = False

    def __init__(self, *, embodiment: str | None = None, side: str = "right",
                 agent_key: str | None = None) -> None:
        from ttp_rl.spaces.embodiments import get_embodiment

        if side not in ("right", "left"):
            raise ValueError(f"side must be 'right' or 'left', got {side!r}")
        self.emb = get_embodiment(embodiment or self.embodiment)
        self.side, self.agent_key = side, agent_key
        self.native_dim = self.emb.native_dim
        #: field name -> its native slice (looked up once: the action path runs every step)
        self.fields = {f.field: self.emb.field_slice(f.field) for f in self.emb.fields}
        self.arm_field = f"{side}_arm_joints"
        self.eef_position_field = f"{side}_eef_position"
        self.eef_rotation_field = f"{side}_eef_rotation"

    def field(self, name: str) -> slice:
        """The native slice of field ``name`` (``KeyError`` listing the fields if unknown)."""
        got = self.fields.get(name)
        return self.emb.field_slice(name) if got is None else got

    def check(self, agent_uid: str | None = None, control_mode: str | None = None) -> None:
        """Raise ``ValueError`` unless this IO serves ``agent_uid`` with ``control_mode`` (each
        checked where given: the unified actions need the controller, the native state does
        not)."""
        if self.agents and agent_uid is not None and agent_uid not in self.agents:
            raise ValueError(f"{type(self).__name__} ({self.emb.name}) serves agents "
                             f"{list(self.agents)}, not {agent_uid!r}")
        if control_mode is not None and control_mode not in self.control_modes:
            raise ValueError(f"{self.emb.name} on {agent_uid!r}: unified actions support "
                             f"control_mode {list(self.control_modes)}, got {control_mode!r}")

    @abc.abstractmethod
    def native_fields(self) -> list[str]:
        """The embodiment fields this robot reads, in :meth:`native_list` order."""

    # -- state -----------------------------------------------------------------------------------
    def agent_of(self, ms_env):
        """This robot's ManiSkill agent in ``ms_env`` (``KeyError`` lists a two-arm task's)."""
        if self.agent_key is None:
            return ms_env.agent
        agents = getattr(ms_env.agent, "agents_dict", None)
        if agents is None or self.agent_key not in agents:
            raise KeyError(f"{self.emb.name}: no agent {self.agent_key!r} in the env; agents: "
                           f"{list(agents or [getattr(ms_env.agent, 'uid', '?')])}")
        return agents[self.agent_key]

    def bind(self, ms_env) -> None:
        """Cache the SAPIEN objects read every step (after each reset: a reconfiguration
        rebuilds them)."""
        agent = self.agent_of(ms_env)
        self.robot_px = agent.robot._objs[0]  # the articulation (CPU physics, one env)
        self.root_px = agent.robot.root._objs[0]
        tcp = getattr(agent, "tcp", None)
        self.tcp_px = None if tcp is None else tcp._objs[0]
        names = [j.name for j in agent.robot.active_joints]  # ManiSkill's names, qpos order
        self._joint_index = {n: i for i, n in enumerate(names)}

    def joint_indices(self, names) -> list[int]:
        """qpos indices of the named active joints (``KeyError`` lists the agent's joints)."""
        try:
            return [self._joint_index[n] for n in names]
        except KeyError as err:
            raise KeyError(f"{self.emb.name}: the agent has no active joint {err.args[0]!r}; "
                           f"joints: {list(self._joint_index)}") from None

    def tcp_pose(self) -> list[float]:
        """The tcp pose in the robot root frame: position (3) and axis-angle (3), floats."""
        rel = self.root_px.entity_pose.inv() * self.tcp_px.entity_pose
        return [*rel.p.tolist(), *axis_angle(rel.q)]

    @abc.abstractmethod
    def native_list(self) -> list[float]:
        """The native state, ``native_dim`` Python floats."""

    # -- actions ---------------------------------------------------------------------------------
    @abc.abstractmethod
    def to_controller(self, native: torch.Tensor, *, control_mode: str,
                      rotation: torch.Tensor | None = None) -> torch.Tensor:
        """Native vector ``[*B, native_dim]`` -> controller action ``[*B, A]``.

        ``rotation`` ``[*B, 3, 3]``: the tcp's root-frame rotation matrix, used instead of the
        native axis-angle where given (exact near a rotation by pi, where axis-angle is not)."""

    @abc.abstractmethod
    def from_controller(self, action: torch.Tensor, state: torch.Tensor, *,
                        control_mode: str) -> torch.Tensor:
        """Controller action ``[*B, A]`` -> native vector ``[*B, native_dim]``; the dims the
        controller does not set come from the current native ``state``, so the vector is a
        consistent target (e.g. to record a scripted controller's demos)."""

    def _native_ee(self, action: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """``state`` with its tcp pose fields set from ``pd_ee_pose``'s ``action[..., :6]``."""
        rc = _rc()
        aa = rc.matrix_to_axis_angle(rc.euler_angles_to_matrix(action[..., 3:6], "XYZ"))
        out = state.clone()
        out[..., self.field(self.eef_position_field)] = action[..., :3]
        out[..., self.field(self.eef_rotation_field)] = aa
        return out

    def _ee_pose(self, native: torch.Tensor, rotation: torch.Tensor | None) -> torch.Tensor:
        """``[*B, 6]``: tcp position and XYZ Euler angles (``pd_ee_pose``'s convention)."""
        rc = _rc()
        if rotation is None:
            rotation = rc.axis_angle_to_matrix(native[..., self.field(self.eef_rotation_field)])
        euler = rc.matrix_to_euler_angles(rotation, "XYZ")  # [*B, 3]
        return torch.cat([native[..., self.field(self.eef_position_field)], euler], -1)


class PandaGripperIO(RobotIO):
    """``franka_gripper`` on ManiSkill's panda: 7 joints, tcp pose, gripper opening [0, 1].

    ``pd_ee_pose``: ``[*B, 7]`` = tcp position (root frame), XYZ Euler angles, gripper command
    in [-1, 1]; ``pd_joint_pos``: ``[*B, 8]`` = 7 joints, gripper. The dims a controller does
    not execute are ignored.
    """

    embodiment = "franka_gripper"
    agents = ("panda", "panda_wristcam")
    control_modes = ("pd_ee_pose", "pd_joint_pos")
    eef = True

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.gripper_field = "gripper" if self.side == "right" else "left_gripper"

    def native_fields(self) -> list[str]:
        return [self.arm_field, self.eef_position_field, self.eef_rotation_field,
                self.gripper_field]

    def native_list(self) -> list[float]:
        qpos = self.robot_px.qpos  # [9] numpy float32
        grip = float((qpos[7] + qpos[8]) / (2 * FINGER_MAX))
        return [*qpos[:7].tolist(), *self.tcp_pose(), grip]  # [14]

    @staticmethod
    def gripper_command(opening: torch.Tensor) -> torch.Tensor:
        """Gripper opening ``[*B, 1]`` in [0, 1] -> the controller's normalised command."""
        return (opening * FINGER_MAX - GRIPPER_Q_MIN) / (GRIPPER_Q_MAX - GRIPPER_Q_MIN) * 2 - 1

    def to_controller(self, native, *, control_mode, rotation=None):
        grip = self.gripper_command(native[..., self.field(self.gripper_field)])
        if control_mode == "pd_joint_pos":
            joints = native[..., self.field(self.arm_field)]
            return torch.cat([joints, grip], dim=-1)  # [*B, 8]
        return torch.cat([self._ee_pose(native, rotation), grip], dim=-1)  # [*B, 7]

    def from_controller(self, action, state, *, control_mode):
        grip = (action[..., -1:] + 1) / 2 * (GRIPPER_Q_MAX - GRIPPER_Q_MIN) + GRIPPER_Q_MIN
        out = self._native_ee(action, state) if control_mode == "pd_ee_pose" else state.clone()
        if control_mode == "pd_joint_pos":
            out[..., self.field(self.arm_field)] = action[..., :7]
        out[..., self.field(self.gripper_field)] = grip / FINGER_MAX
        return out  # [*B, native_dim]


class PandaInspireIO(RobotIO):
    """``franka_inspire`` on ``panda_inspire_right`` (:mod:`ttp_rl.envs.robots.panda_inspire`).

    Native: 7 arm joints, tcp pose, the hand's 6 driven joints in :data:`~ttp_rl.spaces.
    embodiments.INSPIRE_DOF_NAMES` order (little, ring, middle, index, thumb bend = CMC pitch,
    thumb rotate = CMC yaw; radians). ``pd_ee_pose``: ``[*B, 12]`` = tcp position, XYZ Euler
    angles, the 6 hand joint targets in the controller's order (thumb CMC yaw, thumb CMC pitch,
    index, middle, ring, pinky MCP); ``pd_joint_pos``: ``[*B, 13]`` = 7 joints, 6 hand joints.
    """

    embodiment = "franka_inspire"
    agents = ("panda_inspire_right",)
    control_modes = ("pd_ee_pose", "pd_joint_pos")
    eef = True
    #: the controller's hand joints, as positions in the native hand field (INSPIRE_DOF_NAMES);
    #: the order is its own inverse (a reversal)
    CONTROLLER_FROM_NATIVE = [5, 4, 3, 2, 1, 0]

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.hand_field = f"{self.side}_inspire"

    def native_fields(self) -> list[str]:
        return [self.arm_field, self.eef_position_field, self.eef_rotation_field, self.hand_field]

    def bind(self, ms_env) -> None:
        super().bind(ms_env)
        from ttp_rl.envs.robots.panda_inspire import ARM_JOINTS, HAND_DRIVEN_JOINTS

        self._arm = self.joint_indices(ARM_JOINTS)
        hand = self.joint_indices(HAND_DRIVEN_JOINTS)  # controller order
        self._hand = [hand[self.CONTROLLER_FROM_NATIVE.index(k)] for k in range(6)]

    def native_list(self) -> list[float]:
        q = self.robot_px.qpos.tolist()  # float32 values as Python floats
        return [*(q[i] for i in self._arm), *self.tcp_pose(), *(q[i] for i in self._hand)]

    def to_controller(self, native, *, control_mode, rotation=None):
        hand = native[..., self.field(self.hand_field)][..., self.CONTROLLER_FROM_NATIVE]  # [*B, 6]
        if control_mode == "pd_joint_pos":
            joints = native[..., self.field(self.arm_field)]
            return torch.cat([joints, hand], dim=-1)  # [*B, 13]
        return torch.cat([self._ee_pose(native, rotation), hand], dim=-1)  # [*B, 12]

    def from_controller(self, action, state, *, control_mode):
        hand = action[..., -6:][..., self.CONTROLLER_FROM_NATIVE]  # [*B, 6], native order
        out = self._native_ee(action, state) if control_mode == "pd_ee_pose" else state.clone()
        if control_mode == "pd_joint_pos":
            out[..., self.field(self.arm_field)] = action[..., :7]
        out[..., self.field(self.hand_field)] = hand
        return out  # [*B, native_dim]


class JointPositionIO(RobotIO):
    """Any agent whose native fields are its active joints' positions, in the agent's order
    (``pd_joint_pos``: the action is the same vector). The only agent of a task reads every
    field of the embodiment; an agent of a two-arm task its ``{side}_...`` fields."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        names = [f.field for f in self.emb.fields]
        if self.agent_key is not None:
            names = [n for n in names if n.startswith(f"{self.side}_")]
        self._names = names
        #: this robot's native dims, in its joint order
        self._index = [i for n in names for i in range(self.native_dim)[self.field(n)]]
        self._to_controller: list[int] | None = None  # read from the controller at bind()

    def native_fields(self) -> list[str]:
        return list(self._names)

    def bind(self, ms_env) -> None:
        super().bind(ms_env)
        n = len(self._joint_index)
        if n != len(self._index):
            raise ValueError(f"embodiment {self.emb.name!r} gives the {self.side} robot "
                             f"{len(self._index)} native dims ({self._names}) but the agent has "
                             f"{n} active joints: {list(self._joint_index)}")
        # the controller's joints need not be in qpos order (e.g. the allegro hand's): its
        # action k drives the joint at native dim _to_controller[k]
        controller = self.agent_of(ms_env).controller
        subs = getattr(controller, "controllers", {"": controller})
        names = [j.name for sub in subs.values() for j in getattr(sub, "joints", ())]
        size = sum(int(sub.single_action_space.shape[0]) for sub in subs.values())
        if sorted(names) != sorted(self._joint_index) or size != n:
            raise ValueError(f"{self.emb.name}: JointPositionIO needs one controller action per "
                             f"active joint; the controller drives {names} with {size} actions, "
                             f"the agent's joints are {list(self._joint_index)} (write a RobotIO "
                             f"subclass for this robot)")
        self._to_controller = [self._index[self._joint_index[name]] for name in names]

    def native_list(self) -> list[float]:
        return self.robot_px.qpos.tolist()

    def _order(self) -> list[int]:
        order = self._to_controller
        if order is None:
            raise RuntimeError(f"{type(self).__name__} ({self.emb.name}): bind() it to the env "
                               f"first (the controller's joint order is read there)")
        return order

    def to_controller(self, native, *, control_mode, rotation=None):
        return native[..., self._order()]  # [*B, joints], the controller's order

    def from_controller(self, action, state, *, control_mode):
        out = state.clone()
        out[..., self._order()] = action
        return out  # [*B, native_dim]


#: embodiment name -> its RobotIO class (:func:`make_robot_io` falls back to JointPositionIO).
ROBOT_IO: dict[str, type[RobotIO]] = {
    cls.embodiment: cls for cls in (PandaGripperIO, PandaInspireIO)
}


def make_robot_io(embodiment: str, agent_uid: str | None = None,
                  control_mode: str | None = None, *, io: str | type[RobotIO] | None = None,
                  side: str = "right", agent_key: str | None = None) -> RobotIO:
    """The :class:`RobotIO` of ``embodiment`` on ``agent_uid``, checked by :meth:`RobotIO.check`
    for the agent and ``control_mode`` where given.

    ``io``: the class (or ``"module:Class"``, a :class:`~ttp_rl.envs.task_spec.RobotSpec`'s
    ``io``); default the embodiment's in :data:`ROBOT_IO`, else :class:`JointPositionIO`.
    ``side`` / ``agent_key``: as :class:`RobotIO` (one robot of a two-arm task)."""
    if isinstance(io, str):
        from ttp_rl.envs.task_spec import resolve

        io = resolve(io)
    if io is not None and not (isinstance(io, type) and issubclass(io, RobotIO)):
        raise TypeError(f"io must be a RobotIO subclass or 'module:Class', got {io!r}")
    cls = io or ROBOT_IO.get(embodiment, JointPositionIO)
    out = cls(embodiment=embodiment, side=side, agent_key=agent_key)
    out.check(agent_uid, control_mode)
    return out
