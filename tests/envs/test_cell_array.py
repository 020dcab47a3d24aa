"""The Inspire cell-array sensor (CellArraySensor): zero without contact, pressure rising with the
press, a press on one finger pad landing on that finger's cells and its region's taxels."""

import numpy as np
import pytest
import torch

from ttp_rl import keys
from ttp_rl.envs.robots.inspire_arrays import inspire_cell_arrays

pytestmark = pytest.mark.sim

PRESS_ID = "TtpInspirePadPress-v0"
NATIVE = keys.tactile_native_key("inspire_right")


def test_patch_weights_fill_the_contact_polygon():
    """A contact's corner points spread its force over the cells inside their polygon (pure
    numpy: the sensor's method on a stand-in with one 8 x 14 palm array)."""
    from ttp_rl.envs.cell_array import CellArraySensor
    from ttp_rl.envs.gel_pad import pad_grid

    palm = inspire_cell_arrays("right")[-1]
    probe = CellArraySensor.__new__(CellArraySensor)  # only the geometry _patch_weights reads
    probe.config = type("C", (), {"pads": (palm,)})()
    probe._grids, probe._uv = [palm.grid], [pad_grid(palm.size, palm.grid).numpy()]
    square = np.array([[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]])
    w = probe._patch_weights(0, square)
    assert w.sum() == pytest.approx(1.0)
    cells = probe._uv[0][w > 0]
    grow = 0.5 * np.hypot(0.044 / 14, 0.040 / 8)  # half a cell's diagonal
    assert (np.abs(cells) <= 0.01 + grow + 1e-9).all()  # inside the square, grown
    assert (w > 0).sum() > 20  # a patch, not a point
    one = probe._patch_weights(0, square[:1])  # a single point: its own cell
    assert (one > 0).sum() >= 1 and one.sum() == pytest.approx(1.0)
    off = probe._patch_weights(0, square + 0.2)  # off the array: nothing sensed
    assert off.sum() == 0


def _register_press_env():
    """A task from a few lines: the arm + Inspire hand, the declared cell arrays and a
    kinematic probe pressed into the index finger's proximal pad by ``depth``."""
    import ttp_rl.envs.robots.panda_inspire  # noqa: F401
    from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec
    from ttp_rl.envs.tasks.base import TactileTask
    from ttp_rl.envs.vulkan import import_sapien

    sapien = import_sapien()
    from mani_skill.envs.sapien_env import BaseEnv
    from mani_skill.utils.registration import REGISTERED_ENVS, register_env

    if PRESS_ID in REGISTERED_ENVS:
        return
    spec = TaskSpec(name="InspirePadPress", env_id=PRESS_ID, embodiment="franka_inspire",
                    robots=(RobotSpec("panda_inspire_right"),), instruction="press",
                    sensors=(SensorSpec("inspire_right", kind="inspire_piezo",
                                        pads=inspire_cell_arrays("right"),
                                        options={"max_pressure": 1.0e6}),))

    class PadPressEnv(TactileTask, BaseEnv):
        SUPPORTED_ROBOTS = ["panda_inspire_right"]
        task_spec = spec

        def __init__(self, *args, depth=1e-3, robot_uids="panda_inspire_right", **kwargs):
            self.depth = float(depth)
            super().__init__(*args, robot_uids=robot_uids, **kwargs)

        @property
        def _default_sensor_configs(self):
            return []

        def _load_agent(self, options):
            super()._load_agent(options, sapien.Pose(p=[-0.615, 0, 0]))

        def _load_scene(self, options):
            builder = self.scene.create_actor_builder()
            builder.add_box_collision(half_size=[0.003, 0.002, 0.003])
            builder.initial_pose = sapien.Pose(p=[0, 0, 1])
            self.probe = builder.build_kinematic(name="probe")
            self.load_tactile()

        def _initialize_episode(self, env_idx, options):
            self.agent.reset(self.agent.keyframes["rest"].qpos)
            self.agent.robot.set_pose(sapien.Pose(p=[-0.615, 0, 0]))
            self.reset_tactile(options)

        def place_probe(self):
            """The probe's face ``depth`` into the index pad, at its centre."""
            pad = next(p for p in self.tactile_sensors["inspire_right"].config.pads
                       if p.name == "index_pad")
            link = next(lk for lk in self.agent.robot.get_links() if lk.name == pad.link_name)
            n = np.asarray(pad.normal)
            centre = np.asarray(pad.origin) + n * (0.002 - self.depth)  # box half 2 mm along n
            u = np.asarray(pad.u_axis)
            rot = np.stack([u, n, np.cross(u, n)], 1)  # box axes (u, n, u x n) in the link frame
            mat = np.eye(4)
            mat[:3, :3], mat[:3, 3] = rot, centre
            local = sapien.Pose(mat)
            self.probe.set_pose(link._objs[0].entity_pose * local)

        def evaluate(self):
            return {"success": torch.zeros(1, dtype=torch.bool)}

    register_env(PRESS_ID, max_episode_steps=50)(PadPressEnv)


def _press(depth: float, steps: int = 3):
    from ttp_rl.envs.env import ManiSkillTactileEnv

    _register_press_env()
    env = ManiSkillTactileEnv(PRESS_ID, control_mode="pd_joint_pos",
                              env_kwargs={"depth": depth})
    td = env.reset()
    before = td[NATIVE].clone()
    hold = env.robot_io.to_controller(env.native_state()[None], control_mode="pd_joint_pos")[0]
    for _ in range(steps):
        env.ms_env.place_probe()
        td = env.step(td.set(keys.ACTION_KEY, hold))["next"]
    sensor = env.sensors["inspire_right"]
    per_array = {p.name: float(sensor.pad_reading(p.name).sum()) for p in sensor.config.pads}
    out = before, td[NATIVE].clone(), td[keys.TACTILE_KEY].clone(), per_array
    env.close()
    return out


def test_a_press_on_the_index_pad_lands_on_its_cells_and_taxels():
    from ttp_rl.spaces.tactile_robot import INSPIRE_GRIDS
    from ttp_rl.spaces.taxels import group_uv, load_taxel_layout

    before, native, tactile, per_array = _press(1e-3)
    assert not before.any()  # zero without contact
    assert native.shape == (1062,)
    assert per_array["index_pad"] > 0
    assert all(v == 0 for k, v in per_array.items() if k != "index_pad"), per_array
    right = tactile[keys.HAND_NAMES.index("right")]  # [351]
    index, _ = group_uv(load_taxel_layout(), INSPIRE_GRIDS["index_pad"][2])
    mask = torch.zeros(351, dtype=torch.bool)
    mask[index] = True
    assert right[mask].sum() > 0 and not right[~mask].any()  # only the pad's region
    assert not tactile[keys.HAND_NAMES.index("left")].any()


def test_pressure_rises_with_the_press():
    sums = [sum(_press(depth)[3].values()) for depth in (0.5e-3, 3e-3)]
    assert 0 < sums[0] < sums[1], sums
