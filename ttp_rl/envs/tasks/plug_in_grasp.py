"""TactilePlugInGrasp-v1: PlugIn with the plug held at a random height that only touch reveals.

A task file on the shared layer: TactilePlugIn-v1 (:mod:`ttp_rl.envs.tasks.plug_in`) with its
grasp keyword arguments set, its own declaration and its observation-only expert
(:class:`~ttp_rl.envs.experts.plug_in_grasp.PlugInGraspExpert`). Importing this module imports
sapien / mani_skill and registers the env ids.
"""

from __future__ import annotations

import dataclasses

from ttp_rl.envs.vulkan import import_sapien

import_sapien()  # before mani_skill imports sapien

from mani_skill.utils.registration import register_env  # noqa: E402

from ttp_rl.envs.tasks.plug_in import PLUG_IN, TactilePlugInEnv  # noqa: E402

__all__ = ["PLUG_IN_GRASP", "TactilePlugInGraspEnv", "TactilePlugInGraspOODEnv"]

#: its declaration: PlugIn's, with its own name, ids and expert
PLUG_IN_GRASP = dataclasses.replace(
    PLUG_IN, name="PlugInGrasp", env_id="TactilePlugInGrasp-v1",
    ood_env_id="TactilePlugInGraspOOD-v1",
    expert="ttp_rl.envs.experts.plug_in_grasp:PlugInGraspExpert")


@register_env("TactilePlugInGrasp-v1", max_episode_steps=150)
class TactilePlugInGraspEnv(TactilePlugInEnv):
    """TactilePlugIn-v1 with the plug held at a random height that only touch reveals.

    The gripper holds the plug base 13 mm above its centre, so the base's top edge crosses the
    gel pads (rows 3-8 of 16 over the +-4 mm draw); the height deviation ``s`` (+-4 mm, uniform
    per episode) is 8x the slots' 0.5 mm clearance, the plug starts ``s`` off the socket's axis
    while the arm sits where the nominal grasp would be aligned, and a 64 px camera does not
    resolve 4 mm. The pads' imprint does: the edge moves one 1.16 mm taxel row per ~1.2 mm of
    ``s``. The pads and the plug grip at friction 1 (gel rubber; with the scene's 0.3 the push
    slid a plug held above the axis down into the slots: 4 of 10 touch-blind insertions, 2 of
    10 at friction 1). Everything else is TactilePlugIn-v1 (the start on the socket's axis in y
    and yaw, the occluded mouth, the clearance).
    """

    task_spec = PLUG_IN_GRASP

    def __init__(self, *args, grasp_height: float = 0.013, grasp_offset_z: float = 0.004,
                 grip_friction: float = 1.0, **kwargs) -> None:
        super().__init__(*args, grasp_height=grasp_height, grasp_offset_z=grasp_offset_z,
                         grip_friction=grip_friction, **kwargs)


@register_env("TactilePlugInGraspOOD-v1", max_episode_steps=150)
class TactilePlugInGraspOODEnv(TactilePlugInGraspEnv):
    """TactilePlugInGrasp-v1's out-of-distribution split: the socket rendered black."""

    def __init__(self, *args, socket_color=(0.02, 0.02, 0.02, 1.0), **kwargs) -> None:
        super().__init__(*args, socket_color=socket_color, **kwargs)
