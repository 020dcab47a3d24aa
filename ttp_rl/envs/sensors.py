"""A task's tactile sensors, built from their declarations, over one contact pass per step.

:class:`TactileSensors` builds every :class:`~ttp_rl.envs.task_spec.SensorSpec` of a task into
its sensor (:data:`SENSOR_CLASSES`: one per kind of the one vocabulary
:data:`ttp_rl.spaces.adapter.TACTILE_SENSORS`), reads ``scene.px.get_contacts()`` once per control
step and hands the list to each sensor's ``capture``. ``rest_contacts`` are the step's contacts on
no sensor (a task's own force metrics read them). :func:`make_projector` gives each sensor's
projector into one hand's 351 taxels.

The kinds and their native readings (``field[0]``):

- ``gripper_gel_pad``: :class:`~ttp_rl.envs.tactile_sensor.ContactTactileSensor`, indentation
  ``[P, H, W]`` (m);
- ``inspire_piezo``: :class:`~ttp_rl.envs.cell_array.CellArraySensor`, raw counts ``[cells]``;
- ``fingertip_3axis``: :class:`~ttp_rl.envs.fingertip_force.FingertipForceSensor`, force
  ``[n_fingers, 3]`` (N, ``(u, v, normal)`` in each fingertip's frame, signed).

Every sensor exposes, for the env: ``uid``, ``field`` / ``field_np`` (its native reading with
ManiSkill's env batch of 1 in front, and that tensor's numpy memory), ``saturation`` (the
reading's bound), optionally ``signed`` (True: the reading spans ``[-saturation, saturation]``;
absent / False: ``[0, saturation]``), ``force_rows`` ``[P, 3]`` (``(normal, u, v)``),
``normal_force`` and ``force_finite``.
"""

from __future__ import annotations

from ttp_rl import keys
from ttp_rl.envs.task_spec import SensorSpec

__all__ = ["SENSOR_CLASSES", "TactileSensors", "build_sensor", "make_projector"]

#: sensor kind -> ``(module, config class, sensor class)``, imported when first built.
SENSOR_CLASSES: dict[str, tuple[str, str, str]] = {
    "gripper_gel_pad": (
        "ttp_rl.envs.tactile_sensor", "ContactTactileSensorConfig", "ContactTactileSensor"),
    "inspire_piezo": ("ttp_rl.envs.cell_array", "CellArraySensorConfig", "CellArraySensor"),
    "fingertip_3axis": (
        "ttp_rl.envs.fingertip_force", "FingertipForceSensorConfig", "FingertipForceSensor"),
}


def build_sensor(spec: SensorSpec, scene, articulation, *, control_dt: float,
                 gravity: tuple[float, float, float]):
    """The sensor of ``spec`` on ``articulation`` (a ManiSkill articulation)."""
    import importlib

    if spec.kind not in SENSOR_CLASSES:
        raise ValueError(f"sensor {spec.uid!r}: no simulated model of kind {spec.kind!r}; "
                         f"simulated kinds: {list(SENSOR_CLASSES)}")
    module, config_name, sensor_name = SENSOR_CLASSES[spec.kind]
    mod = importlib.import_module(module)
    kwargs = dict(uid=spec.uid, pads=tuple(spec.pads), grid=tuple(spec.grid),
                  noise_std=float(spec.noise_std), **spec.options)
    if spec.kind == "gripper_gel_pad":
        kwargs.update(kind=spec.kind, control_dt=float(control_dt), gravity=tuple(gravity))
    if spec.kind == "fingertip_3axis":
        del kwargs["grid"]  # a 3-axis sensor has no taxel grid
    return getattr(mod, sensor_name)(getattr(mod, config_name)(**kwargs), scene, articulation)


def make_projector(spec: SensorSpec, sensor):
    """The projector of ``sensor`` (built from ``spec``) into one hand's ``[351]`` taxels.

    The env checks the reading is finite and the sensor model keeps it in its range, so the
    projector's own (host-syncing) checks are off. Defaults taken from the sensor: a gel pad's
    ``pad_shape``, a cell array's ``full_scale``; for ``fingertip_3axis``, ``finger_names`` from
    the pads' names (each pad's ``name`` is its finger, e.g. ``"index"``; ``ValueError`` if a pad
    is unnamed and ``spec.projector`` gives none) and ``force_ref`` a quarter of the sensor's
    range (a normal force at the range's limit maps to ``1 - exp(-4)``, about 0.98).
    """
    from ttp_rl.spaces.tactile_robot import make_tactile_projector

    kwargs = dict(spec.projector)
    if spec.kind == "gripper_gel_pad":
        kwargs.setdefault("pad_shape", tuple(sensor.config.grid))
    if spec.kind == "inspire_piezo":
        kwargs.setdefault("full_scale", float(sensor.saturation))
    if spec.kind == "fingertip_3axis":
        if "finger_names" not in kwargs:
            names = tuple(p.name for p in spec.pads)
            if None in names:
                raise ValueError(f"sensor {spec.uid!r}: name every fingertip pad by its finger "
                                 f"(pad names {names}) or give projector={{'finger_names': ...}}")
            kwargs["finger_names"] = names
        kwargs.setdefault("force_ref", float(sensor.saturation) / 4)
    return make_tactile_projector(spec.kind, validate=False, **kwargs)


class TactileSensors:
    """The sensors of a task, read from one contact pass per control step.

    Args:
        specs: the sensor declarations.
        scene: the ManiSkill scene.
        agent: the task's ManiSkill agent, or for two arms ManiSkill's multi-agent (its
            ``agents_dict`` maps uids to agents: a spec's ``agent`` names one).

    Keyword Args:
        control_dt: time between captures (s).
        gravity: the scene's gravity (m/s^2).
    """

    def __init__(self, specs, scene, agent, *, control_dt: float,
                 gravity: tuple[float, float, float]) -> None:
        self.specs = tuple(specs)
        self.scene = scene
        agents = getattr(agent, "agents_dict", None)
        self.sensors = []
        for spec in self.specs:
            if agents is not None:
                if spec.agent not in agents:
                    raise KeyError(f"sensor {spec.uid!r}: agent {spec.agent!r} is not one of the "
                                   f"task's agents {list(agents)}")
                robot = agents[spec.agent].robot
            else:
                robot = agent.robot
            self.sensors.append(build_sensor(spec, scene, robot, control_dt=control_dt,
                                             gravity=gravity))
        self.hands = [keys.HAND_NAMES.index(s.hand) for s in self.specs]
        self.contacts: list = []  # the last pass's contacts, all of them
        self.rest_contacts: list = []

    def __len__(self) -> int:
        return len(self.sensors)

    def __iter__(self):
        return iter(self.sensors)

    def __getitem__(self, uid: str):
        for sensor in self.sensors:
            if sensor.uid == uid:
                return sensor
        raise KeyError(f"no tactile sensor {uid!r}; sensors: {[s.uid for s in self.sensors]}")

    def reset(self, seed: int | None = None) -> None:
        """Zero every reading and reseed the noise (sensor ``k`` gets ``seed + k``)."""
        for k, sensor in enumerate(self.sensors):
            sensor.reset(seed=None if seed is None else int(seed) + k)
        self.contacts = []
        self.rest_contacts = []

    def capture(self) -> None:
        """One contact pass: every sensor reads this step's contacts."""
        self.contacts = contacts = self.scene.px.get_contacts()
        for sensor in self.sensors:
            sensor.capture(contacts)
        if not self.sensors:
            self.rest_contacts = contacts
        elif len(self.sensors) == 1:
            self.rest_contacts = self.sensors[0].rest_contacts
        else:  # on no sensor: in every sensor's rest
            rest = set.intersection(*({id(c) for c in s.rest_contacts} for s in self.sensors))
            self.rest_contacts = [c for c in contacts if id(c) in rest]
