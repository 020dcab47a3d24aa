"""Peeling-v1 (the Inspire hand holding the peeler): a skin patch peels at its thresholds and not
below or above (a scripted press and stroke through the held peeler), the palm array's counts
follow the blade's force, the touch-regulated expert peels where its blind twin does not, and
bad keyword arguments are refused."""

import math

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.sim

ID = "Peeling-v1"
TOP = math.pi / 2  # the top skin column (the grid's middle)
COUNTS_PER_NEWTON = 270.0  # the palm array's summed counts per newton (the expert's)


def _counts(u) -> float:
    return float(u.tactile_sensors["inspire_right"].field_np[0].sum())


def _press(env, *, depth: float, speed: float, steps: int = 14, seed: int = 100):
    """Reset ``env`` (a gymnasium ManiSkill env), bring the blade down on the top column until
    it touches, press it ``depth`` (m) past that and stroke it along the axis at ``speed`` (m/s).
    Returns the forces (N), speeds and palm counts seen once settled, the free-air counts and
    the patches peeled."""
    from ttp_rl.envs.peeling_geometry import (
        NOMINAL_RADIUS,
        VEGETABLE_X,
        column_normal,
        hand_blade_tcp_position,
        hand_tcp_rotation,
    )
    from ttp_rl.envs.tasks.peeling_inspire import ROOT
    from ttp_rl.envs.transforms import _rc

    u = env.unwrapped
    env.reset(seed=seed)
    rot = _rc().matrix_to_euler_angles(torch.tensor(hand_tcp_rotation(TOP), dtype=torch.float32)
                                       [None], "XYZ")[0]
    pre = hand_blade_tcp_position(VEGETABLE_X - 0.03, TOP, 0.01, NOMINAL_RADIUS) - np.array(ROOT)
    inward = -column_normal(TOP)

    def act(p):
        return torch.cat([torch.as_tensor(p, dtype=torch.float32), rot, torch.zeros(6)])[None]

    for _ in range(25):
        env.step(act(pre))
    free = _counts(u)
    a = 0.0
    while u.blade_force < 0.3:  # approach until the blade touches
        a += 3e-4
        assert a < 0.04, "the blade never reached the vegetable"
        env.step(act(pre + inward * a))
    forces, speeds, counts = [], [], []
    dt = 1.0 / u.control_freq
    for k in range(steps):
        env.step(act(pre + inward * (a + depth) + np.array([speed * dt * k, 0.0, 0.0])))
        if k >= 5:  # settled
            forces.append(u.blade_force)
            speeds.append(u.blade_speed)
            counts.append(_counts(u))
    return np.array(forces), np.array(speeds), np.array(counts), free, int(u.skin.removed.sum()), u


def test_a_patch_peels_in_band_and_fast_and_not_below_or_above(gym_env):
    low, high = gym_env.unwrapped.force_band
    # in band and fast: patches come off, each a "removed" event, at forces within the band
    forces, speeds, _, _, peeled, u = _press(gym_env, depth=0.0, speed=0.05)
    assert low < np.median(forces) < high and np.median(speeds) > u.min_speed
    assert peeled >= 3
    removed = [e for e in u.skin.events if e["kind"] == "removed"]
    assert len(removed) == peeled and all(low <= e["force"] <= high for e in removed)
    # in band, held still (the contact's speed below the 2 cm/s minimum): nothing
    forces, speeds, _, _, peeled, u = _press(gym_env, depth=0.0005, speed=0.0)
    assert low < np.median(forces) < high and np.median(speeds) < u.min_speed
    assert peeled == 0
    # a light touch, fast: below the band, nothing
    forces, speeds, _, _, peeled, u = _press(gym_env, depth=-0.0006, speed=0.05)
    assert 0 < forces.max() and np.median(forces) < low and np.median(speeds) > u.min_speed
    assert peeled == 0
    # pressed hard, fast: above the band, nothing peels; violations, and a gouge fails
    forces, speeds, _, _, peeled, u = _press(gym_env, depth=0.003, speed=0.05, steps=10)
    assert forces.min() > high and np.median(speeds) > u.min_speed
    assert peeled == 0 and u.skin.violations > 0
    assert any(e["kind"] == "violation" and e["force"] > high for e in u.skin.events)
    info = u.evaluate()
    assert float(info["violations"][0]) == u.skin.violations
    assert bool(info["fail"][0]) == (u.peak_force > u.gouge_force)


def test_the_palm_array_feels_the_blade_force(gym_env):
    """The blade's force pushes the held handle into the palm: the arrays' counts over their
    free-air value rise with it, ~270 per newton (what the expert reads)."""
    felt, true = [], []
    for depth in (0.0, 0.0008, 0.0016):
        forces, _, counts, free, _, u = _press(gym_env, depth=depth, speed=0.0, steps=10)
        felt.append((np.median(counts) - free) / COUNTS_PER_NEWTON)
        true.append(np.median(forces))
        names = [p.name for p, f in zip(u.tactile_sensors["inspire_right"].config.pads,
                                        u.tactile_sensors["inspire_right"].normal_force,
                                        strict=True) if abs(f) > 1e-3]
        assert names == ["palm"]  # the handle loads the palm array alone
    assert true[0] < true[1] < true[2] and felt[0] < felt[1] < felt[2]
    assert felt == pytest.approx(true, rel=0.15, abs=0.15)


def test_the_expert_peels_by_touch_and_not_blind():
    from ttp_rl import keys
    from ttp_rl.envs.evaluate import TouchZeroed
    from ttp_rl.envs.experts.peeling_inspire import PeelingInspireExpert
    from ttp_rl.envs.transforms import make_tactile_env

    expert = PeelingInspireExpert()
    assert set(expert.in_keys) == {keys.STATE_KEY, keys.tactile_native_key("inspire_right"),
                                   "is_init"}
    env = make_tactile_env(ID, history_length=0, max_episode_steps=300)
    try:
        cm = {}
        for blind in (False, True):
            env.set_seed(104)  # the vegetable's axis 9 mm above nominal
            policy = TouchZeroed(PeelingInspireExpert()) if blind else PeelingInspireExpert()
            rollout = env.rollout(300, policy, break_when_any_done=True)
            info = rollout[-1]["next", keys.ENV_INFO_KEY]
            cm[blind] = float(info["peeled_cm"])
    finally:
        env.close()
    assert cm[False] > 25.0 and cm[True] < 5.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(grip_stiffness=0.0), "grip_stiffness"),
    (dict(grip_preload=-1.0), "grip_preload"),
    (dict(grip_torsion=-1.0), "grip_torsion"),
    (dict(tactile_noise=-0.1), "tactile_noise"),
    (dict(skin_theta=(2.0, 1.0)), "skin_theta"),
    (dict(vegetable_position=(0.0, float("nan"), 0.1)), "vegetable_position"),
    (dict(force_band=(3.0, 2.0)), "force_band"),
])
def test_bad_keyword_arguments_are_refused(kwargs, match):
    from ttp_rl.envs.tasks.peeling_inspire import PeelingInspireEnv

    with pytest.raises(ValueError, match=match):
        PeelingInspireEnv(**kwargs)


def test_bad_expert_arguments_are_refused():
    from ttp_rl.envs.experts.peeling_inspire import PeelingInspireExpert

    with pytest.raises(ValueError, match="columns"):
        PeelingInspireExpert(columns=0)
    with pytest.raises(ValueError, match="touch_force"):
        PeelingInspireExpert(touch_force=3.0, target_force=2.5)


def test_the_declaration():
    from ttp_rl.envs.tasks import get_task

    spec = get_task("Peeling")
    assert len(spec.instruction.encode()) <= 61
    assert spec.metrics[0] == "peeled_cm" and spec.category == "contact-rich & fragile"
    assert spec.paper_task == "Peeling (Inspire)" and spec.embodiment == "franka_inspire"
    assert spec.splits == {"id": "Peeling-v1", "ood": "PeelingOOD-v1"}
