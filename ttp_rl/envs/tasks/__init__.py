"""ttp_rl's ManiSkill tasks, one per file (ManiSkill's task-file conventions).

Importing a task module imports sapien / mani_skill and registers its env ids; this package
itself imports nothing heavy. :func:`register_tasks` imports them all; :data:`TASK_MODULES`
maps each env id to its module (used by :class:`ttp_rl.envs.env.ManiSkillTactileEnv`).
"""

from __future__ import annotations

import importlib

__all__ = ["TASK_MODULES", "register_tasks", "task_module"]

#: env id -> module that registers it.
TASK_MODULES: dict[str, str] = {
    "TactilePlugIn-v1": "ttp_rl.envs.tasks.plug_in",
    "TactilePlugInOOD-v1": "ttp_rl.envs.tasks.plug_in",
}


def task_module(env_id: str):
    """Import (and so register) the module of ``env_id``; ManiSkill's own ids import mani_skill."""
    if env_id in TASK_MODULES:
        return importlib.import_module(TASK_MODULES[env_id])
    from ttp_rl.envs.vulkan import import_sapien

    import_sapien()
    return importlib.import_module("mani_skill.envs")


def register_tasks() -> None:
    """Import every ttp_rl task module (registers all ids with ManiSkill / gymnasium)."""
    for module in sorted(set(TASK_MODULES.values())):
        importlib.import_module(module)
