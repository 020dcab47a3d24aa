"""The unified eef rotation relative to the gripper-down reference: exact round trip, continuity."""

import math

import pytest
import torch

from ttp_rl import keys

pytestmark = pytest.mark.sim


def test_reference_pose_is_zero_and_maps_invert():
    from ttp_rl.envs.transforms import eef_rotation_from_reference, eef_rotation_to_reference

    down = torch.tensor([[math.pi, 0.0, 0.0], [-math.pi + 1e-4, 0.0, 0.0]])
    assert eef_rotation_to_reference(down).norm(dim=-1).max() < 1e-3
    g = torch.Generator().manual_seed(0)
    rel = (torch.rand(64, 3, generator=g) - 0.5) * 2.0  # |angle| < pi
    back = eef_rotation_to_reference(eef_rotation_from_reference(rel))
    torch.testing.assert_close(back, rel, atol=1e-5, rtol=0)


def test_unified_to_pd_ee_pose_round_trip_exact():
    from ttp_rl.envs.transforms import (
        UnifiedActionTransform,
        eef_rotation_to_reference,
        native_to_unified_action,
    )
    from ttp_rl.spaces.embodiments import get_embodiment

    emb = get_embodiment("franka_gripper")
    t = UnifiedActionTransform(control_mode="pd_ee_pose", eef_reference=True)
    g = torch.Generator().manual_seed(1)
    native = torch.rand(32, 14, generator=g)
    native[:, 10:13] = (torch.rand(32, 3, generator=g) - 0.5) * 2.0  # relative rotation
    action = t._inv_apply_transform(emb.to_unified(native))  # [32, 7] controller action
    back = native_to_unified_action(action, native, control_mode="pd_ee_pose")  # absolute rot
    back[:, 10:13] = eef_rotation_to_reference(back[:, 10:13])
    torch.testing.assert_close(back[:, 7:], native[:, 7:], atol=1e-5, rtol=0)


def test_eef_rotation_continuous_over_expert_episode():
    from ttp_rl.envs.experts.plug_in import PlugInExpert
    from ttp_rl.envs.transforms import make_tactile_env
    from ttp_rl.spaces.action import slot

    env = make_tactile_env("TactilePlugIn-v1", history_length=0)
    try:
        env.set_seed(0)
        td = env.rollout(150, PlugInExpert(seed=0), break_when_any_done=True)
    finally:
        env.close()
    assert bool(td.get(("next", *keys.SUCCESS_KEY))[-1])
    rot = td.get(keys.STATE_KEY)[:, slot("eef_rotation")]  # [T, 3]
    assert rot.norm(dim=-1).max() < 0.5  # near the gripper-down reference, far from pi
    assert (rot[1:] - rot[:-1]).norm(dim=-1).max() < 0.1  # no 2 pi flips between steps
    act = td.get(keys.ACTION_KEY)[:, slot("eef_rotation")]
    assert (act[1:] - act[:-1]).norm(dim=-1).max() < 0.1
