"""ttp_rl's ManiSkill tasks, one per file (ManiSkill's task-file conventions).

Importing a task module imports sapien / mani_skill and registers its env ids; this package
itself imports nothing heavy. :data:`TASKS` names every task (its short name -> the module
declaring it and its in-distribution env id), :data:`TASK_MODULES` maps each env id to its
module (used by :class:`ttp_rl.envs.env.ManiSkillTactileEnv`), :func:`get_task` gives a task's
declaration (:class:`~ttp_rl.envs.task_spec.TaskSpec`) by name or env id.

A new task adds one entry to :data:`TASKS` and its ids to :data:`TASK_MODULES` (or calls
:func:`register_task` from its own module).
"""

from __future__ import annotations

import importlib

__all__ = ["TASKS", "TASK_MODULES", "get_task", "register_task", "register_tasks",
           "task_module"]

#: task name -> (module, its in-distribution env id).
TASKS: dict[str, tuple[str, str]] = {
    "PlugIn": ("ttp_rl.envs.tasks.plug_in", "TactilePlugIn-v1"),
    "PlugInAxial": ("ttp_rl.envs.tasks.plug_in_axial", "TactilePlugInAxial-v1"),
    "SoftHard": ("ttp_rl.envs.tasks.soft_hard", "SoftHard-v1"),
    "PickPlaceChips": ("ttp_rl.envs.tasks.pick_place_chips", "PickPlaceChips-v1"),
    "VaseWiping": ("ttp_rl.envs.tasks.vase_wiping", "VaseWiping-v1"),
    "PeelingGripper": ("ttp_rl.envs.tasks.peeling_gripper", "PeelingGripper-v1"),
    "Peeling": ("ttp_rl.envs.tasks.peeling_inspire", "Peeling-v1"),
}

#: env id -> module that registers it.
TASK_MODULES: dict[str, str] = {
    "TactilePlugIn-v1": "ttp_rl.envs.tasks.plug_in",
    "TactilePlugInOOD-v1": "ttp_rl.envs.tasks.plug_in",
    "TactilePlugInAxial-v1": "ttp_rl.envs.tasks.plug_in_axial",
    "TactilePlugInAxialOOD-v1": "ttp_rl.envs.tasks.plug_in_axial",
    "SoftHard-v1": "ttp_rl.envs.tasks.soft_hard",
    "SoftHardOOD-v1": "ttp_rl.envs.tasks.soft_hard",
    "PickPlaceChips-v1": "ttp_rl.envs.tasks.pick_place_chips",
    "PickPlaceChipsOOD-v1": "ttp_rl.envs.tasks.pick_place_chips",
    "VaseWiping-v1": "ttp_rl.envs.tasks.vase_wiping",
    "VaseWipingOOD-v1": "ttp_rl.envs.tasks.vase_wiping",
    "PeelingGripper-v1": "ttp_rl.envs.tasks.peeling_gripper",
    "PeelingGripperOOD-v1": "ttp_rl.envs.tasks.peeling_gripper",
    "Peeling-v1": "ttp_rl.envs.tasks.peeling_inspire",
    "PeelingOOD-v1": "ttp_rl.envs.tasks.peeling_inspire",
}


def register_task(spec, module: str) -> None:
    """Name a task declared in ``module`` (e.g. a user's own task file, at its import)."""
    TASKS[spec.name] = (module, spec.env_id)
    for env_id in spec.splits.values():
        TASK_MODULES[env_id] = module


def task_module(env_id: str):
    """Import (and so register) the module of ``env_id``; ManiSkill's own ids import mani_skill."""
    if env_id in TASK_MODULES:
        return importlib.import_module(TASK_MODULES[env_id])
    from ttp_rl.envs.vulkan import import_sapien

    import_sapien()
    return importlib.import_module("mani_skill.envs")


def get_task(name: str):
    """The :class:`~ttp_rl.envs.task_spec.TaskSpec` of a task, by name (``"SoftHard"``) or by
    one of its env ids (``"SoftHard-v1"``); an unknown one raises ``KeyError`` listing them."""
    if name in TASKS:
        module, env_id = TASKS[name]
    elif name in TASK_MODULES:
        module, env_id = TASK_MODULES[name], name
    else:
        raise KeyError(f"unknown task {name!r}; registered tasks: {', '.join(TASKS)} (env ids: "
                       f"{', '.join(TASK_MODULES)})")
    importlib.import_module(module)
    from mani_skill.utils.registration import REGISTERED_ENVS

    spec = getattr(REGISTERED_ENVS[env_id].cls, "task_spec", None)
    if spec is None:
        raise KeyError(f"{env_id!r} ({module}) declares no task_spec")
    return spec


def register_tasks() -> None:
    """Import every ttp_rl task module (registers all ids with ManiSkill / gymnasium)."""
    for module in sorted(set(TASK_MODULES.values())):
        importlib.import_module(module)
