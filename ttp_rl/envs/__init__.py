"""Simulated touch for ManiSkill / SAPIEN: tactile sensor, TorchRL env, transforms, tasks.

``import ttp_rl.envs`` is cheap: sapien / mani_skill are imported (after
:func:`ttp_rl.envs.vulkan.ensure_vulkan`) only when an env, a task or the sensor is first used.

Public names (resolved lazily):

- :class:`ManiSkillTactileEnv` (``ttp_rl.envs.env``)
- :func:`make_tactile_env`, :class:`UnifiedActionTransform`, :class:`TactileHistoryTransform`,
  :func:`chunked_policy` (``ttp_rl.envs.transforms``)
- :class:`GelPadModel`, :class:`PiezoArrayModel` (``ttp_rl.envs.gel_pad``)
- :class:`ContactTactileSensor`, :class:`ContactTactileSensorConfig`
  (``ttp_rl.envs.tactile_sensor``)
- :class:`TactilePadConfig` (``ttp_rl.envs.pads``)
- :class:`PlugInExpert` (``ttp_rl.envs.experts.plug_in``), :class:`PlugInAxialExpert`
  (``ttp_rl.envs.experts.plug_in_axial``), :class:`SoftHardExpert`
  (``ttp_rl.envs.experts.soft_hard``)
- :class:`TaskSpec`, :class:`SensorSpec`, :class:`RobotSpec` (``ttp_rl.envs.task_spec``),
  :func:`get_task` (``ttp_rl.envs.tasks``): the task declarations
- :class:`TactileSensors` (``ttp_rl.envs.sensors``), :class:`CellArraySensor`
  (``ttp_rl.envs.cell_array``), :class:`RobotIO` (``ttp_rl.envs.robot_io``)
- :func:`make_env_actor` (``ttp_rl.envs.actor``), :func:`ensure_demos`
  (``ttp_rl.envs.demo_cache``)
- :func:`evaluate_policy`, :func:`evaluate_task`, :class:`TouchZeroed` (``ttp_rl.envs.evaluate``)
- :func:`ensure_vulkan`, :class:`VulkanUnavailableError`, :class:`MissingAssetError`
  (``ttp_rl.envs.vulkan``)
"""

from __future__ import annotations

import importlib

_LAZY = {
    "ManiSkillTactileEnv": "ttp_rl.envs.env",
    "make_tactile_env": "ttp_rl.envs.transforms",
    "UnifiedActionTransform": "ttp_rl.envs.transforms",
    "TactileHistoryTransform": "ttp_rl.envs.transforms",
    "chunked_policy": "ttp_rl.envs.transforms",
    "GelPadModel": "ttp_rl.envs.gel_pad",
    "PiezoArrayModel": "ttp_rl.envs.gel_pad",
    "ContactTactileSensor": "ttp_rl.envs.tactile_sensor",
    "ContactTactileSensorConfig": "ttp_rl.envs.tactile_sensor",
    "TactilePadConfig": "ttp_rl.envs.pads",
    "PlugInExpert": "ttp_rl.envs.experts.plug_in",
    "SoftHardExpert": "ttp_rl.envs.experts.soft_hard",
    "PlugInAxialExpert": "ttp_rl.envs.experts.plug_in_axial",
    "compare_reports": "ttp_rl.envs.compare",
    "TaskSpec": "ttp_rl.envs.task_spec",
    "SensorSpec": "ttp_rl.envs.task_spec",
    "RobotSpec": "ttp_rl.envs.task_spec",
    "get_task": "ttp_rl.envs.tasks",
    "TactileSensors": "ttp_rl.envs.sensors",
    "CellArraySensor": "ttp_rl.envs.cell_array",
    "FingertipForceSensor": "ttp_rl.envs.fingertip_force",
    "FingertipForceSensorConfig": "ttp_rl.envs.fingertip_force",
    "MultiAgentIO": "ttp_rl.envs.multi_agent_io",
    "make_task_io": "ttp_rl.envs.multi_agent_io",
    "RobotIO": "ttp_rl.envs.robot_io",
    "make_env_actor": "ttp_rl.envs.actor",
    "ensure_demos": "ttp_rl.envs.demo_cache",
    "evaluate_policy": "ttp_rl.envs.evaluate",
    "evaluate_task": "ttp_rl.envs.evaluate",
    "TouchZeroed": "ttp_rl.envs.evaluate",
    "ensure_vulkan": "ttp_rl.envs.vulkan",
    "VulkanUnavailableError": "ttp_rl.envs.vulkan",
    "MissingAssetError": "ttp_rl.envs.vulkan",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'ttp_rl.envs' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
