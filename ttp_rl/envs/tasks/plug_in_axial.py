"""TactilePlugInAxial-v1: the former PlugIn design, the plug gripped at its centre on the socket's axis.

A task file on the shared layer: TactilePlugIn-v1 (:mod:`ttp_rl.envs.tasks.plug_in`) with the
grasp at the plug base's centre (the pads cover the base's whole side, so the imprint does not
move with the grasp), no grasp deviation and the scene's friction, with its own declaration and
its expert (:class:`~ttp_rl.envs.experts.plug_in_axial.PlugInAxialExpert`, which reads the
privileged plug and goal poses). Here the plug starts on the socket's axis, so vision and
proprioception suffice (measured, 10 episodes per split: post-trained TTP 6/10 ID, 3/10 OOD, the
tactile-blind policy 4/10, 7/10); it is kept to reproduce those figures. Importing this module
imports sapien / mani_skill and registers the env ids.
"""

from __future__ import annotations

import dataclasses

from ttp_rl.envs.vulkan import import_sapien

import_sapien()  # before mani_skill imports sapien

from mani_skill.utils.registration import register_env  # noqa: E402

from ttp_rl.envs.tasks.plug_in import PLUG_IN, TactilePlugInEnv  # noqa: E402

__all__ = ["PLUG_IN_AXIAL", "TactilePlugInAxialEnv", "TactilePlugInAxialOODEnv"]

#: its declaration: PlugIn's, with its own name, ids, expert and revision
PLUG_IN_AXIAL = dataclasses.replace(
    PLUG_IN, name="PlugInAxial", env_id="TactilePlugInAxial-v1",
    ood_env_id="TactilePlugInAxialOOD-v1",
    expert="ttp_rl.envs.experts.plug_in_axial:PlugInAxialExpert", revision=1)


@register_env("TactilePlugInAxial-v1", max_episode_steps=150)
class TactilePlugInAxialEnv(TactilePlugInEnv):
    """TactilePlugIn-v1 with the plug gripped at its base's centre, on the socket's axis.

    The former TactilePlugIn-v1: ``grasp_height = grasp_offset_z = 0`` (the pads cover the
    base's whole 24 mm side) and the scene's friction 0.3 on the pads (``grip_friction=None``);
    everything else is TactilePlugIn-v1's.
    """

    task_spec = PLUG_IN_AXIAL

    def __init__(self, *args, grasp_height: float = 0.0, grasp_offset_z: float = 0.0,
                 grip_friction: float | None = None, **kwargs) -> None:
        super().__init__(*args, grasp_height=grasp_height, grasp_offset_z=grasp_offset_z,
                         grip_friction=grip_friction, **kwargs)


@register_env("TactilePlugInAxialOOD-v1", max_episode_steps=150)
class TactilePlugInAxialOODEnv(TactilePlugInAxialEnv):
    """TactilePlugInAxial-v1's out-of-distribution split: the socket rendered black."""

    def __init__(self, *args, socket_color=(0.02, 0.02, 0.02, 1.0), **kwargs) -> None:
        super().__init__(*args, socket_color=socket_color, **kwargs)
