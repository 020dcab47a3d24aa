"""What a tactile task declares: its robots, their embodiment, its sensors, instruction and splits.

A task file (``ttp_rl/envs/tasks/*.py``, ManiSkill's task-file conventions) sets ``task_spec`` on
its ManiSkill env class to a :class:`TaskSpec`; everything task-specific lives there. The env
wrapper (:class:`~ttp_rl.envs.env.ManiSkillTactileEnv`), the transforms, evaluation
(:mod:`ttp_rl.envs.evaluate`) and the recipes read it and hold no task or robot constants. The
sensors are built from their :class:`SensorSpec` s by :class:`ttp_rl.envs.sensors.TactileSensors`
(one contact pass per step for all of them). Plain dataclasses: importing this module does not
import sapien / mani_skill.

Examples:
    >>> from ttp_rl.envs.pads import panda_gel_pads
    >>> spec = TaskSpec(
    ...     name="Toy", env_id="Toy-v1", embodiment="franka_gripper",
    ...     robots=(RobotSpec("panda"),), instruction="touch the cube",
    ...     sensors=(SensorSpec("gel_pads", kind="gripper_gel_pad", pads=panda_gel_pads()),))
    >>> spec.splits
    {'id': 'Toy-v1'}
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from ttp_rl import keys
from ttp_rl.envs.pads import TactilePadConfig

__all__ = ["SensorSpec", "RobotSpec", "TaskSpec", "resolve"]


@dataclass(frozen=True)
class SensorSpec:
    """One tactile sensor: the links it covers, its native model and its hand.

    Args:
        uid: the sensor's name; its native reading is ``("observation", "tactile_native", uid)``.

    Keyword Args:
        kind: its native model, one of :data:`ttp_rl.spaces.adapter.TACTILE_SENSORS` (the one
            vocabulary of sensor kinds): ``"gripper_gel_pad"`` (indentation field ``[P, H, W]``,
            :class:`~ttp_rl.envs.tactile_sensor.ContactTactileSensor`), ``"inspire_piezo"``
            (cell pressures, flat ``[cells]`` in raw counts,
            :class:`~ttp_rl.envs.cell_array.CellArraySensor`), ``"fingertip_3axis"`` (a 3-axis
            force per fingertip ``[n, 3]`` in N, :class:`~ttp_rl.envs.fingertip_force.
            FingertipForceSensor`).
        pads: the sensing surfaces (their links, poses, sizes; per-pad grids for cell arrays).
        hand: which unified hand it projects into (``"left"`` / ``"right"``).
        agent: the ManiSkill agent carrying it in a two-arm task (its key in ManiSkill's
            ``agents_dict``, ``"{uid}-{i}"``: :attr:`TaskSpec.agent_keys`); ``None``: the only
            one.
        grid: ``(H, W)`` of pads without their own grid.
        noise_std: read-out noise as a fraction of the saturation value.
        options: the sensor class's other configuration fields (e.g. ``model_kwargs``).
        projector: keyword arguments of the projector into the 351 taxels
            (:func:`ttp_rl.spaces.tactile_robot.make_tactile_projector`).
    """

    uid: str
    kind: str
    pads: tuple[TactilePadConfig, ...]
    hand: str = "right"
    agent: str | None = None
    grid: tuple[int, int] = (16, 12)
    noise_std: float = 0.0
    options: dict = field(default_factory=dict)
    projector: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        from ttp_rl.spaces.adapter import TACTILE_SENSORS

        if self.kind not in TACTILE_SENSORS or self.kind in ("none", "mano_surface"):
            sim = [k for k in TACTILE_SENSORS if k not in ("none", "mano_surface")]
            raise ValueError(f"sensor {self.uid!r}: kind {self.kind!r} is not a simulated "
                             f"sensor kind; known: {sim}")
        if self.hand not in keys.HAND_NAMES:
            raise ValueError(f"sensor {self.uid!r}: hand {self.hand!r} must be one of "
                             f"{keys.HAND_NAMES}")
        if not self.pads:
            raise ValueError(f"sensor {self.uid!r}: needs at least one pad")


@dataclass(frozen=True)
class RobotSpec:
    """One ManiSkill agent of a task.

    Args:
        uid: the ManiSkill agent uid (``"panda"``, ``"panda_inspire_right"``, ...).

    Keyword Args:
        io: a :class:`~ttp_rl.envs.robot_io.RobotIO` subclass as ``"module:Class"``
            (``None``: the embodiment's in :data:`~ttp_rl.envs.robot_io.ROBOT_IO`, else joint
            positions).
        side: which arm of the embodiment it is (``"right"``; ``"left"`` for the second arm of a
            two-arm embodiment, whose native fields are the ``left_...`` ones).
    """

    uid: str
    io: str | None = None
    side: str = "right"

    def __post_init__(self) -> None:
        if self.side not in ("right", "left"):
            raise ValueError(f"robot {self.uid!r}: side must be 'right' or 'left', "
                             f"got {self.side!r}")


@dataclass(frozen=True)
class TaskSpec:
    """Everything task-specific about one tactile task.

    Args:
        name: the task's short name (``"PlugIn"``, ``"SoftHard"``; a recipe's ``task=``).
        env_id: the registered ManiSkill id of its in-distribution split.

    Keyword Args:
        embodiment: the registered embodiment (:mod:`ttp_rl.spaces.embodiments`) of its robot(s).
        robots: its agents; two for a two-arm task (ManiSkill's tuple ``robot_uids``).
        instruction: the language instruction.
        sensors: its tactile sensors.
        ood_env_id: the registered id of its out-of-distribution split (``None``: none).
        metrics: ``info`` entries evaluation summarises (besides ``success``).
        touch_info: ``info`` entries that are tactile readings (e.g. the pads' net forces): a
            tactile-blind policy sees them zeroed with the touch
            (:class:`~ttp_rl.envs.evaluate.TouchZeroed`).
        control_mode: the controller its unified actions drive.
        expert: the scripted expert as ``"module:Class"`` (a TensorDict module writing the
            unified action; built with keyword arguments ``seed`` and ``embodiment``).
        cameras: the task's cameras, in the order of the image stack (their dataset names).
        control_freq: control steps per second (the demos' fps).
        category: the paper's task category (``"fine-grained"``, ``"contact-rich & fragile"``,
            ``"vision defect"``).
        paper_task: the paper's task it ports.
        score: the task's headline measure, higher is better: ``"success"`` (the success
            rate) or one of ``metrics`` (Peeling's ``peeled_cm``, the paper's own measure); the
            benchmark suite (:mod:`ttp_rl.suite.report`) reports it first.
        revision: the task's design revision: raise it when its dynamics or defaults change
            under the same name (cached demos and expert reports are keyed by it).
    """

    name: str
    env_id: str
    embodiment: str
    robots: tuple[RobotSpec, ...]
    instruction: str
    sensors: tuple[SensorSpec, ...] = ()
    ood_env_id: str | None = None
    metrics: tuple[str, ...] = ()
    touch_info: tuple[str, ...] = ()
    control_mode: str = "pd_ee_pose"
    expert: str | None = None
    cameras: tuple[str, ...] = ("base_camera",)
    control_freq: int = 20
    category: str = ""
    paper_task: str = ""
    score: str = "success"
    revision: int = 1

    def __post_init__(self) -> None:
        from ttp_rl.spaces.embodiments import get_embodiment

        emb = get_embodiment(self.embodiment)
        if not self.robots:
            raise ValueError(f"task {self.name!r}: declares no robot")
        sides = [r.side for r in self.robots]
        if len(set(sides)) != len(sides):
            raise ValueError(f"task {self.name!r}: its robots' sides {sides} are not distinct")
        if self.score != "success" and self.score not in self.metrics:
            raise ValueError(f"task {self.name!r}: score {self.score!r} is neither 'success' nor "
                             f"one of its metrics {list(self.metrics)}")
        uids = [s.uid for s in self.sensors]
        if len(set(uids)) != len(uids):
            raise ValueError(f"task {self.name!r}: sensor uids {uids} are not distinct")
        for s in self.sensors:
            if s.kind != emb.tactile_sensor:
                raise ValueError(f"task {self.name!r}: sensor {s.uid!r} is {s.kind!r} but "
                                 f"embodiment {emb.name!r} has {emb.tactile_sensor!r} sensors")
            if s.hand not in emb.tactile_hands:
                raise ValueError(f"task {self.name!r}: sensor {s.uid!r} is on the {s.hand} hand; "
                                 f"{emb.name!r} senses {list(emb.tactile_hands)}")
            if len(self.robots) > 1 and s.agent not in self.agent_keys:
                raise ValueError(f"task {self.name!r}: sensor {s.uid!r} names agent {s.agent!r}; "
                                 f"a two-arm task's sensor names one of {self.agent_keys}")
            if len(self.robots) == 1 and s.agent not in (None, self.agent_keys[0]):
                raise ValueError(f"task {self.name!r}: sensor {s.uid!r} names agent {s.agent!r}; "
                                 f"the task's only agent is {self.agent_keys[0]!r}")

    @property
    def splits(self) -> dict[str, str]:
        """Split name -> env id: ``{"id": env_id, "ood": ood_env_id}`` (without a missing OOD)."""
        out = {"id": self.env_id}
        if self.ood_env_id is not None:
            out["ood"] = self.ood_env_id
        return out

    @property
    def robot_uids(self) -> str | tuple[str, ...]:
        """ManiSkill's ``robot_uids``: one uid, or a tuple for two arms."""
        uids = tuple(r.uid for r in self.robots)
        return uids[0] if len(uids) == 1 else uids

    @property
    def agent_keys(self) -> tuple[str, ...]:
        """The agents' keys in ManiSkill's ``agents_dict`` (``"{uid}-{i}"``; for one robot, its
        uid): a two-arm task's dict actions and sensor ``agent`` use them."""
        if len(self.robots) == 1:
            return (self.robots[0].uid,)
        return tuple(f"{r.uid}-{i}" for i, r in enumerate(self.robots))

    def make_expert(self, **kwargs):
        """The scripted expert (``ValueError`` when the task declares none)."""
        if self.expert is None:
            raise ValueError(f"task {self.name!r} declares no scripted expert")
        return resolve(self.expert)(**kwargs)


def resolve(path: str):
    """The object at ``"module:attribute"``."""
    module, _, attr = path.partition(":")
    if not attr:
        raise ValueError(f"expected 'module:attribute', got {path!r}")
    return getattr(importlib.import_module(module), attr)
