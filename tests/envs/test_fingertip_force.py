"""The 3-axis fingertip force sensor (FingertipForceSensor) on ManiSkill's allegro touch hand: zero
without contact, a press on the index fingertip read on that finger only (in its frame, as
ManiSkill's own net contact force, rising with the press), its taxels only, the env's specs,
saturation, seeded noise, a non-finite contact and a missing link."""

import dataclasses
import types

import numpy as np
import pytest
import torch

from ttp_rl import keys

pytestmark = pytest.mark.sim

PRESS_ID = "TtpAllegroTipPress-v0"
UID = "fingertips"
NATIVE = keys.tactile_native_key(UID)
#: the allegro touch hand's fingertip FSR links (finger -> link), in the reading's order
TIPS = {"index": "link_3.0_tip_fsr", "middle": "link_7.0_tip_fsr", "ring": "link_11.0_tip_fsr",
        "thumb": "link_15.0_tip_fsr"}
#: the 12 joints of the test embodiment (thumb, index, middle): a right hand has 12 unified dims
#: (``dexhand_position`` and its extension), so the ring finger's 4 are left out of the state
STATE_JOINTS = (*(f"joint_{i}.0" for i in range(12, 16)), *(f"joint_{i}.0" for i in range(8)))
INDEX_DISTAL = 3  # joint_3.0 in the pd_joint_pos action (the controller's joint_0.0..15.0 order)


def fingertip_pads():
    """Each FSR box's outer face (x = 10.8 + 1.5 mm in its link frame): normal +x (the palm
    side), u across the finger (+y), v = n x u along it (+z, towards the tip). The FSR box is
    its own link beside the tip's rounded mesh (``link_3.0_tip``, ...): a pad reads its link's
    load only, so the press below is deep enough for the box to carry it."""
    from ttp_rl.envs.pads import TactilePadConfig

    return tuple(TactilePadConfig(link, origin=(0.0123, 0.0, 0.0), normal=(1.0, 0.0, 0.0),
                                  u_axis=(0.0, 1.0, 0.0), size=(0.0228, 0.0168), name=finger)
                 for finger, link in TIPS.items())


@pytest.fixture(scope="module")
def press_task():
    """A task from a few lines: the fixed-base allegro touch hand, fingers up, palm towards +x,
    and a static block 0.5 mm off the index fingertip's palm side; flexing the index's distal
    joint presses its FSR pad on the block."""
    from ttp_rl.envs.robot_io import ROBOT_IO, RobotIO
    from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec
    from ttp_rl.envs.tasks import TASK_MODULES, TASKS, register_task
    from ttp_rl.envs.tasks.base import TactileTask
    from ttp_rl.envs.vulkan import import_sapien
    from ttp_rl.spaces.adapter import Embodiment, FieldMap
    from ttp_rl.spaces.embodiments import EMBODIMENTS, register_embodiment

    sapien = import_sapien()
    from mani_skill.envs.sapien_env import BaseEnv
    from mani_skill.utils.registration import REGISTERED_ENVS, register_env

    name = "test_allegro_touch"
    register_embodiment(Embodiment(
        name=name, native_dim=12, hands=("right",), tactile_hands=("right",),
        tactile_sensor="fingertip_3axis",
        fields=(FieldMap("hand", "dexhand_position", STATE_JOINTS[:6]),
                FieldMap("hand_extension", "dexhand_position", STATE_JOINTS[6:], offset=6))))

    class ThreeFingerIO(RobotIO):
        """The embodiment's 12 joints by name (state only: the test drives the controller)."""

        embodiment = name

        def native_fields(self):
            return ["hand", "hand_extension"]

        def bind(self, ms_env):
            super().bind(ms_env)
            self._q = self.joint_indices(STATE_JOINTS)

        def native_list(self):
            q = self.robot_px.qpos.tolist()
            return [q[i] for i in self._q]

        def to_controller(self, native, *, control_mode, rotation=None):
            raise NotImplementedError("state only")

        def from_controller(self, action, state, *, control_mode):
            raise NotImplementedError("state only")

    spec = TaskSpec(name="AllegroTipPress", env_id=PRESS_ID, embodiment=name,
                    robots=(RobotSpec("allegro_hand_right_touch"),), instruction="press",
                    sensors=(SensorSpec(UID, kind="fingertip_3axis", pads=fingertip_pads()),),
                    control_mode="pd_joint_pos")

    class TipPress(TactileTask, BaseEnv):
        SUPPORTED_ROBOTS = ["allegro_hand_right_touch"]
        task_spec = spec

        def __init__(self, *args, robot_uids="allegro_hand_right_touch", **kwargs):
            super().__init__(*args, robot_uids=robot_uids, **kwargs)

        @property
        def _default_sensor_configs(self):
            return []

        def _load_agent(self, options):
            super()._load_agent(options, sapien.Pose(p=[0, 0, 0.5]))

        def _load_scene(self, options):
            builder = self.scene.create_actor_builder()
            builder.add_box_collision(half_size=[0.005, 0.01, 0.01])
            # its -x face 0.5 mm off the straight index fingertip (x = 13 mm), at its middle
            builder.initial_pose = sapien.Pose(p=[0.0185, 0.0582, 0.6466])
            self.block = builder.build_static(name="block")
            self.load_tactile()

        def _initialize_episode(self, env_idx, options):
            self.agent.reset(np.zeros(16))
            self.reset_tactile(options)

        def evaluate(self):
            return {"success": torch.zeros(1, dtype=torch.bool)}

    if PRESS_ID not in REGISTERED_ENVS:
        register_env(PRESS_ID, max_episode_steps=20)(TipPress)
    else:
        REGISTERED_ENVS[PRESS_ID].cls.task_spec = spec
    register_task(spec, __name__)
    ROBOT_IO[name] = ThreeFingerIO
    try:
        yield spec
    finally:
        EMBODIMENTS.pop(name)
        ROBOT_IO.pop(name)
        TASKS.pop(spec.name)
        TASK_MODULES.pop(PRESS_ID)


@pytest.fixture(scope="module")
def env(press_task):
    from ttp_rl.envs.env import ManiSkillTactileEnv

    env = ManiSkillTactileEnv(PRESS_ID)
    try:
        yield env
    finally:
        env.close()


def _press(env, target: float, steps: int = 6):
    """Reset, then flex the index's distal joint to ``target`` (rad) for ``steps`` steps: the
    reset's reading, the last reading and touch, and ManiSkill's net contact force on the index
    FSR link in its pad's frame ``(u, v, -n)``."""
    td = env.reset()
    before = td[NATIVE].clone()
    action = torch.zeros(16)
    action[INDEX_DISTAL] = target
    for _ in range(steps):
        td = env.step(td.set(keys.ACTION_KEY, action))["next"]
    robot = env.ms_env.agent.robot
    world = robot.get_net_contact_forces([TIPS["index"]])[0, 0].double().numpy()  # [3] N
    link = next(lk for lk in robot.get_links() if lk.name == TIPS["index"])
    rot = link._objs[0].entity_pose.to_transformation_matrix()[:3, :3]  # link -> world
    local = rot.T @ world  # [3] in the link frame; the pad's axes are the link's (y, z, x)
    expected = np.array([local[1], local[2], -local[0]])
    return before, td[NATIVE].clone(), td[keys.TACTILE_KEY].clone(), expected


def test_no_contact_reads_zero(env):
    td = env.reset()
    assert td[NATIVE].shape == (4, 3) and td[NATIVE].dtype == torch.float32
    assert not td[NATIVE].any() and not td[keys.TACTILE_KEY].any()
    assert env.sensors[UID].signed and env.sensors[UID].saturation == 20.0


def test_a_press_reads_on_that_finger_only_and_rises_with_the_press(env):
    from ttp_rl.spaces.taxels import load_taxel_layout

    readings = []
    for target in (0.3, 0.5):
        before, native, tactile, expected = _press(env, target)
        assert not before.any()  # the reset's reading: no contact yet
        index = native[0]  # (u, v, normal)
        assert index[2] > 0.2, native  # pressed: a positive normal force
        assert not native[1:].any(), native  # the other fingertips read nothing
        np.testing.assert_allclose(index.numpy(), expected, rtol=1e-4, atol=1e-4)
        # the unified touch: the index finger's distal segment and tip only, right hand only
        right = tactile[keys.HAND_NAMES.index("right")]  # [351]
        mask = load_taxel_layout().region_mask(("index_distal", "index_tip"))
        assert right[mask].sum() > 0 and not right[~mask].any()
        assert not tactile[keys.HAND_NAMES.index("left")].any()
        readings.append(float(index[2]))
    assert readings[0] < readings[1], readings  # a stiffer press reads more


def test_saturation_noise_and_a_nonfinite_contact(env):
    from ttp_rl.envs.fingertip_force import FingertipForceSensor, FingertipForceSensorConfig

    _press(env, 0.5)
    scene, robot, pads = env.ms_env.scene, env.ms_env.agent.robot, fingertip_pads()
    contacts = scene.px.get_contacts()
    small = FingertipForceSensor(FingertipForceSensorConfig(uid="small", pads=pads,
                                                            max_force=0.1), scene, robot)
    small.capture(contacts)
    assert small.field[0, 0, 2] == pytest.approx(0.1)  # the range's limit: the sensor's output
    assert small.force_rows[0, 0] > 0.1  # the simulator's force, unsaturated
    noisy = FingertipForceSensor(FingertipForceSensorConfig(uid="noisy", pads=pads,
                                                            noise_std=0.05), scene, robot)
    draws = []
    for seed in (1, 1, 2):
        noisy.reset(seed=seed)
        noisy.capture([])  # no contact: noise only
        draws.append(noisy.field.clone())
    assert torch.equal(draws[0], draws[1]) and not torch.equal(draws[0], draws[2])
    assert draws[0].abs().max() <= 20.0 and draws[0].std() > 0
    # a contact on the index fingertip whose impulse is NaN: never dropped
    link = next(lk for lk in robot.get_links() if lk.name == TIPS["index"])
    shape = link._objs[0].get_collision_shapes()[0]  # the index FSR box
    point = types.SimpleNamespace(separation=0.0, impulse=np.array([np.nan, 0.0, 0.0]))
    noisy.capture([types.SimpleNamespace(shapes=(shape, object()), points=[point])])
    assert not noisy.force_finite and torch.isnan(noisy.field[0, 0]).all()


def test_the_env_checks(env):
    from torchrl.envs.utils import check_env_specs

    check_env_specs(env)
    spec = env.observation_spec[NATIVE]
    assert spec.shape == (4, 3)
    assert float(spec.space.low.min()) == -20.0 and float(spec.space.high.max()) == 20.0


def test_a_fingertip_on_a_missing_link_raises(press_task):
    from mani_skill.utils.registration import REGISTERED_ENVS

    from ttp_rl.envs.env import ManiSkillTactileEnv

    cls = REGISTERED_ENVS[PRESS_ID].cls
    (sensor,) = press_task.sensors
    bad = dataclasses.replace(sensor, pads=(dataclasses.replace(sensor.pads[0],
                                                                link_name="link_3.0_nail"),))
    cls.task_spec = dataclasses.replace(press_task, sensors=(bad,))
    try:
        with pytest.raises(KeyError, match=r"no link\(s\) \['link_3.0_nail'\].*link_3.0_tip_fsr"):
            ManiSkillTactileEnv(PRESS_ID)
    finally:
        cls.task_spec = press_task


def test_the_projector_takes_its_fingers_from_the_pad_names():
    from ttp_rl.envs.sensors import make_projector
    from ttp_rl.envs.task_spec import SensorSpec

    sensor = types.SimpleNamespace(saturation=20.0)  # what make_projector reads of the sensor
    spec = SensorSpec(UID, kind="fingertip_3axis", pads=fingertip_pads())
    proj = make_projector(spec, sensor)
    assert proj.finger_names == tuple(TIPS) and proj.force_ref == 5.0
    unnamed = dataclasses.replace(spec, pads=tuple(dataclasses.replace(p, name=None)
                                                   for p in spec.pads))
    with pytest.raises(ValueError, match="finger_names"):
        make_projector(unnamed, sensor)
    given = dataclasses.replace(unnamed, projector={"finger_names": tuple(TIPS)})
    assert make_projector(given, sensor).finger_names == tuple(TIPS)
