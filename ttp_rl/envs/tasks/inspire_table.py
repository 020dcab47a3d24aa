"""The shared scene of ttp_rl's panda + Inspire table tasks (SoftHard, PickPlaceChips,
VaseWiping): the robot behind ManiSkill's table, the base camera over the workspace, the 17 cell
arrays with the task's read-out noise, the robot reset to its ``rest`` keyframe.

A task mixes :class:`InspireTableTask` in before ``BaseEnv`` (it is a
:class:`~ttp_rl.envs.tasks.base.TactileTask`), calls :meth:`InspireTableTask.build_table` first
in ``_load_scene`` and :meth:`InspireTableTask.reset_robot` first in ``_initialize_episode``, and
may set ``camera_eye`` / ``camera_target`` (the base camera) and ``render_eye`` /
``render_target`` (the human render camera), as class attributes or, before
``super().__init__``, per instance. Importing this module imports sapien / mani_skill.
"""

from __future__ import annotations

import dataclasses

from ttp_rl.envs.vulkan import import_sapien

sapien = import_sapien()

import numpy as np  # noqa: E402
from mani_skill.sensors.camera import CameraConfig  # noqa: E402
from mani_skill.utils import sapien_utils  # noqa: E402
from mani_skill.utils.scene_builder.table import TableSceneBuilder  # noqa: E402

import ttp_rl.envs.robots.panda_inspire  # noqa: E402,F401  (registers the agent)
from ttp_rl.envs.task_spec import SensorSpec  # noqa: E402
from ttp_rl.envs.tasks.base import TactileTask  # noqa: E402

__all__ = ["InspireTableTask", "ROBOT_BASE"]

#: the robot base's place (world, m): behind the table's centre, as ManiSkill's panda tasks
ROBOT_BASE = (-0.615, 0.0, 0.0)


class InspireTableTask(TactileTask):
    """Mixin of a panda + Inspire task on ManiSkill's table (see the module docstring)."""

    camera_eye: tuple[float, float, float] = (0.3, 0.0, 0.6)
    camera_target: tuple[float, float, float] = (-0.1, 0.0, 0.1)
    render_eye: tuple[float, float, float] = (0.6, 0.7, 0.6)
    render_target: tuple[float, float, float] = (0.0, 0.0, 0.35)
    #: read-out noise of the arrays (fraction of saturation); a task's keyword argument
    tactile_noise: float = 0.0

    @property
    def _default_sensor_configs(self):
        pose = sapien_utils.look_at(eye=list(self.camera_eye), target=list(self.camera_target))
        return [CameraConfig("base_camera", pose=pose, width=128, height=128, fov=np.pi / 2,
                             near=0.01, far=100)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(list(self.render_eye), list(self.render_target))
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1, near=0.01,
                            far=100)

    def sensor_specs(self) -> tuple[SensorSpec, ...]:
        """The declared arrays with the task's ``tactile_noise``."""
        return tuple(dataclasses.replace(s, noise_std=self.tactile_noise)
                     for s in self.task_spec.sensors)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE)))

    def build_table(self) -> None:
        """The table (ManiSkill's ``TableSceneBuilder``, no joint noise)."""
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=0.0)
        self.table_scene.build()

    def reset_robot(self, env_idx) -> None:
        """The table reset, the robot at its ``rest`` keyframe in its place."""
        self.table_scene.initialize(env_idx)
        self.agent.reset(self.agent.keyframes["rest"].qpos)
        self.agent.robot.set_pose(sapien.Pose(p=list(ROBOT_BASE)))
