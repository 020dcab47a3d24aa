"""PeelingGripper-v1: a skin patch peels at its thresholds and not below (a scripted press and
stroke through the held peeler), the touch-regulated expert peels where its blind twin gouges
or misses, and bad keyword arguments are refused."""

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.sim

ID = "PeelingGripper-v1"

def _press(env, *, depth: float, speed: float, steps: int = 14, seed: int = 100):
    """Reset ``env`` (a gymnasium ManiSkill env) and press the blade ``depth`` (m) past the first
    contact on column 0, then stroke it along the axis at ``speed`` (m/s). Returns the forces
    (N) and speeds seen while in contact, and the patches peeled."""
    from ttp_rl.envs.peeling_geometry import ROBOT_ROOT, SKIN_THETA, column_normal
    from ttp_rl.envs.transforms import _rc

    u = env.unwrapped
    env.reset(seed=seed)
    tcp0 = u.agent.tcp.pose.raw_pose[0]
    rot = _rc().matrix_to_axis_angle(_rc().quaternion_to_matrix(tcp0[3:][None]))[0]
    inward = -torch.as_tensor(column_normal(SKIN_THETA[0]), dtype=torch.float32)
    start = tcp0[:3] - torch.tensor(ROBOT_ROOT, dtype=torch.float32)

    def act(p):
        return torch.cat([p, rot, torch.tensor([-1.0])])[None]

    a = 0.0
    while u.blade_force < 0.3:  # approach until the blade touches
        a += 1e-3
        assert a < 0.05, "the blade never reached the vegetable"
        env.step(act(start + inward * a))
    forces, speeds = [], []
    dt = 1.0 / u.control_freq
    for k in range(steps):
        p = start + inward * (a + depth) + torch.tensor([speed * dt * k, 0.0, 0.0])
        env.step(act(p))
        if k >= 4:  # settled
            forces.append(u.blade_force)
            speeds.append(u.blade_speed)
    return np.array(forces), np.array(speeds), int(u.skin.removed.sum()), u


def test_a_patch_peels_in_band_and_fast_and_not_below(gym_env):
    low, high = gym_env.unwrapped.force_band
    # in band and fast: patches come off, each a "removed" event, at forces within the band
    forces, speeds, peeled, u = _press(gym_env, depth=0.001, speed=0.06)
    assert low < np.median(forces) < high and np.median(speeds) > u.min_speed
    assert peeled >= 3
    removed = [e for e in u.skin.events if e["kind"] == "removed"]
    assert len(removed) == peeled and all(low <= e["force"] <= high for e in removed)
    # in band, held still (the contact's speed below the 2 cm/s minimum): nothing
    forces, speeds, peeled, u = _press(gym_env, depth=0.001, speed=0.0)
    assert low < np.median(forces) < high and np.median(speeds) < u.min_speed
    assert peeled == 0
    # a light touch, fast: below the band, nothing
    forces, speeds, peeled, u = _press(gym_env, depth=-0.0008, speed=0.06)
    assert 0 < forces.max() and np.median(forces) < low
    assert peeled == 0

def test_a_press_above_the_band_is_a_violation_and_a_gouge_fails(gym_env):
    forces, _, _, u = _press(gym_env, depth=0.012, speed=0.06, steps=10)
    assert forces.max() > u.force_band[1]
    assert u.skin.violations > 0
    assert any(e["kind"] == "violation" and e["force"] > u.force_band[1] for e in u.skin.events)
    info = u.evaluate()
    assert float(info["violations"][0]) == u.skin.violations
    if forces.max() > u.gouge_force:
        assert bool(info["fail"][0])

def test_the_pads_feel_the_blade_force(gym_env):
    """The blade's force pushes the handle into pad 1 and off pad 0: their difference of
    summed indentation grows with it (what the expert reads)."""
    from ttp_rl.envs.experts.peeling import pad_difference

    u = gym_env.unwrapped
    gym_env.reset(seed=100)
    free = float(pad_difference(u.tactile.field)[0])
    _press(gym_env, depth=0.002, speed=0.0, steps=8)
    pressed = float(pad_difference(u.tactile.field)[0])
    assert (pressed - free) / 2.2e-3 == pytest.approx(u.blade_force, rel=0.35)

def test_the_expert_peels_by_touch_and_not_blind():
    from ttp_rl import keys
    from ttp_rl.envs.evaluate import TouchZeroed
    from ttp_rl.envs.experts.peeling import GEL_PADS, PeelingGripperExpert
    from ttp_rl.envs.transforms import make_tactile_env

    expert = PeelingGripperExpert()
    assert set(expert.in_keys) == {keys.STATE_KEY, GEL_PADS, "is_init"}
    env = make_tactile_env(ID, history_length=0, max_episode_steps=300)
    try:
        cm = {}
        for blind in (False, True):
            env.set_seed(104)  # the vegetable 9 mm nearer than nominal
            policy = TouchZeroed(PeelingGripperExpert(), touch_info=("pad_force",)) if blind \
                else PeelingGripperExpert()
            rollout = env.rollout(300, policy, break_when_any_done=True)
            info = rollout[-1]["next", keys.ENV_INFO_KEY]
            cm[blind] = float(info["peeled_cm"])
            if blind:
                assert bool(info["fail"])  # it pushed to its nominal depth: gouged
    finally:
        env.close()
    assert cm[False] > 25.0 and cm[True] < 5.0

@pytest.mark.parametrize("kwargs, match", [
    (dict(force_band=(3.0, 2.0)), "force_band"),
    (dict(force_band=(1.0, 3.0), gouge_force=2.0), "gouge_force"),
    (dict(radius=(0.03, 0.02)), "radius"),
    (dict(axis_offset=0.05), "axis_offset"),
    (dict(skin_grid=(0, 20)), "skin_grid"),
    (dict(min_speed=-1.0), "min_speed"),
    (dict(camera_fov=4.0), "camera_fov"),
    (dict(grip_torsion=-1.0), "grip_torsion"),
])
def test_bad_keyword_arguments_are_refused(kwargs, match):
    from ttp_rl.envs.tasks.peeling_gripper import PeelingGripperEnv

    with pytest.raises(ValueError, match=match):
        PeelingGripperEnv(**kwargs)

def test_the_instruction_fits_and_the_metric_is_the_peeled_length():
    from ttp_rl.envs.tasks import get_task

    spec = get_task("PeelingGripper")
    assert len(spec.instruction.encode()) <= 61
    assert spec.metrics[0] == "peeled_cm" and spec.category == "contact-rich & fragile"
