"""The shared part of ttp_rl's ManiSkill tasks: the declaration and the sensors built from it.

A task class mixes :class:`TactileTask` in before ManiSkill's ``BaseEnv`` (or a ManiSkill task)
and sets ``task_spec`` (:class:`~ttp_rl.envs.task_spec.TaskSpec`). Its ``_load_scene`` calls
:meth:`TactileTask.load_tactile` once the robot and objects exist; the sensors then capture after
every control step, and :meth:`TactileTask.reset_tactile` zeroes them at an episode's start.

A task whose events depend on contact forces (a chip that breaks, a mark wiped off, a patch of
skin peeled) overrides :meth:`TactileTask.on_control_step`, called after every control step
once the sensors have read it, and reads that step's contacts from
:meth:`TactileTask.step_contacts` (the sensors' own pass, so no second ``get_contacts()``; one of
its own when the task is built without touch): its events then do not depend on whether the
sensors are on.
"""

from __future__ import annotations

from typing import ClassVar

from ttp_rl.envs.task_spec import SensorSpec, TaskSpec

__all__ = ["TactileTask"]


class TactileTask:
    """Mixin of a tactile ManiSkill task (before ``BaseEnv`` in the bases).

    ``tactile_sensors`` (:class:`~ttp_rl.envs.sensors.TactileSensors`) is what
    :class:`~ttp_rl.envs.env.ManiSkillTactileEnv` reads; ``instruction`` is the declaration's.
    """

    task_spec: ClassVar[TaskSpec]

    def __init__(self, *args, tactile: bool = True, **kwargs) -> None:
        """``tactile=False``: the same scene without its sensors (no contact pass, no readings;
        e.g. to measure what touch costs, ``benchmarks/bench_env.py``)."""
        self.tactile_enabled = bool(tactile)
        self._own_contacts = None
        super().__init__(*args, **kwargs)

    @property
    def instruction(self) -> str:
        return self.task_spec.instruction

    def sensor_specs(self) -> tuple[SensorSpec, ...]:
        """The sensors to build (the declaration's; a task may apply its keyword arguments)."""
        return self.task_spec.sensors

    def load_tactile(self) -> None:
        """Build the declared sensors (in ``_load_scene``, after the robot is loaded)."""
        from ttp_rl.envs.sensors import TactileSensors

        specs = self.sensor_specs() if self.tactile_enabled else ()
        self.tactile_sensors = TactileSensors(
            specs, self.scene, self.agent, control_dt=1.0 / self.control_freq,
            gravity=tuple(float(g) for g in self.sim_config.scene_config.gravity))

    def reset_tactile(self, options: dict | None) -> None:
        """Zero the readings (``options["tactile_seed"]`` reseeds the noise)."""
        self.tactile_sensors.reset(seed=None if options is None else options.get("tactile_seed"))

    def step_contacts(self) -> list:
        """This control step's PhysX contacts (all of them; read once per step)."""
        if self.tactile_enabled and self.tactile_sensors.specs:
            return self.tactile_sensors.contacts
        if self._own_contacts is None:
            self._own_contacts = self.scene.px.get_contacts()
        return self._own_contacts

    def on_control_step(self) -> None:
        """A task's per-step events (after the sensors' capture); nothing by default."""

    def _after_control_step(self):
        self._own_contacts = None
        if self.tactile_enabled:
            self.tactile_sensors.capture()
        self.on_control_step()
