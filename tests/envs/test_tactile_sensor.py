"""The contact tactile sensor on TactilePlugIn-v1's gripper pads (simulator)."""

import pytest
import torch

from ttp_rl import keys

GEL = keys.tactile_native_key("gel_pads")  # the gel pads' native reading

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env():
    from ttp_rl.envs.transforms import make_tactile_env

    e = make_tactile_env("TactilePlugIn-v1", history_length=0)
    yield e
    e.close()


def _gripper_dim(env) -> int:
    emb = env.base_env.embodiment
    return int(emb.unified_index()[emb.field_slice("gripper")][0])


def _hold(env, td, opening: float, steps: int):
    """Hold the arm where it is with the gripper at ``opening`` for ``steps`` steps."""
    action = td[keys.STATE_KEY].clone()
    action[_gripper_dim(env)] = opening
    for _ in range(steps):
        td = env.step(td.set(keys.ACTION_KEY, action))["next"]
    return td


def test_zero_without_contact(env):
    env.set_seed(0)
    td = _hold(env, env.reset(), 1.0, 12)  # open: the plug drops away
    assert not td[GEL].any()
    assert not td[keys.TACTILE_KEY].any()
    assert float(td["info", "pad_force"].abs().max()) == 0.0


def test_reading_rises_with_grip_force(env):
    sums, forces = [], []
    for opening in (0.3, 0.15, 0.0):  # finger targets 12, 6, 0 mm on a 15 mm half-width plug
        env.set_seed(0)
        td = _hold(env, env.reset(), opening, 6)
        sums.append(float(td[GEL].sum()))
        forces.append(float(td["info", "pad_force"][:, 0].sum()))
    assert forces[0] > 0.5
    assert forces[0] < forces[1] < forces[2]
    assert sums[0] > 0 and sums[0] < sums[1] <= sums[2]


def test_reading_lands_on_thumb_and_index_pads(env):
    from ttp_rl.spaces.taxels import load_taxel_layout

    env.set_seed(0)
    td = _hold(env, env.reset(), 0.0, 4)
    tactile = td[keys.TACTILE_KEY]  # [2, 351]
    assert td[keys.TACTILE_AVAILABLE_KEY].tolist() == [False, True]
    assert not tactile[0].any()  # left hand: no sensor
    right = tactile[1]
    assert right.min() >= 0 and right.max() <= 1
    layout = load_taxel_layout()
    names = list(layout.region_names)
    region = layout.taxel_region  # [351] region index of each taxel
    thumb = torch.isin(
        region, torch.tensor([names.index(r) for r in ("thumb_distal", "thumb_tip")])
    )
    index = torch.isin(
        region, torch.tensor([names.index(r) for r in ("index_distal", "index_tip")])
    )
    assert right[thumb].sum() > 0 and right[index].sum() > 0
    assert not right[~(thumb | index)].any()
    # both pads squeeze the plug equally: the two fingers read alike
    native = td[GEL]
    assert torch.allclose(native[0].sum(), native[1].sum(), rtol=0.05)


def test_held_grasp_reuses_the_patch_weights(env):
    """A still grasp: the pad/box weights are computed once and reused (the sensor keeps the
    contact shapes alive, so their ids are stable) and the reading stays the same."""
    env.set_seed(0)
    td = _hold(env, env.reset(), 0.0, 8)
    sensor = env.base_env.ms_env.tactile
    cache = dict(sensor._box_weights.cache)
    assert cache  # both pads touch the plug's base
    before = td[GEL].clone()
    td = _hold(env, td, 0.0, 3)
    assert sensor._box_weights.cache.keys() == cache.keys()  # no new entries per step
    assert any(sensor._box_weights.cache[k][1] is w for k, (_, w) in cache.items())  # reused
    assert torch.allclose(td[GEL], before, rtol=0.05, atol=1e-6)


def test_pad_frame_rotation_matches_the_link_matrices(env):
    """The sensor resolves forces in the pad frames from the links' quaternions: the same as
    the pad axes rotated by the links' transformation matrices."""
    import numpy as np

    from ttp_rl.envs.contact_forces import world_to_pad

    env.set_seed(0)
    _hold(env, env.reset(), 0.0, 3)
    sensor = env.base_env.ms_env.tactile
    sensor._read_link_poses()
    f = (0.3, -1.2, 2.5)
    for i, pose in enumerate(sensor._link_poses):
        rot = pose.to_transformation_matrix()[:3, :3]
        want = sensor._frames[i] @ rot.T @ np.asarray(f)  # [3] (n, u, v)
        got = world_to_pad(sensor._link_q[i], sensor._axes[i], f)
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_shear_sums_a_pads_shares_over_its_contacts(env):
    """A pad that touches a held body with several contacts carries the sum of their shares of
    the body's load: splitting a pad's press between two contacts changes nothing."""
    import numpy as np

    env.set_seed(0)
    _hold(env, env.reset(), 0.0, 8)
    sensor = env.base_env.ms_env.tactile
    plug = env.base_env.ms_env.unwrapped._plug_body
    sensor._read_link_poses()
    prev_vel = dict(sensor._prev_vel)

    def pad_forces(pads):  # [(pad, press)] -> per pad [n, u, v], with the same previous velocity
        sensor._prev_vel = dict(prev_vel)
        net = [[0.0, 0.0, 0.0] for _ in sensor._axes]
        sensor._reconstruct_shear([], {id(plug): (plug, pads)}, net, sensor._inv_dt)
        return np.array(net)  # [P, 3]

    whole = pad_forces([(0, 2.0), (1, 2.0)])
    split = pad_forces([(0, 1.5), (1, 2.0), (0, 0.5)])
    assert np.abs(whole[:, 1:]).sum() > 0  # the plug's weight loads the pads tangentially
    np.testing.assert_allclose(split, whole, rtol=1e-6, atol=1e-9)


def test_a_nan_contact_point_is_kept_not_dropped():
    """A NaN impulse or separation reaches the sum (the sensors' force_finite turns False)."""
    import math
    import types

    import numpy as np

    from ttp_rl.envs.contact_forces import loaded_points

    ok = types.SimpleNamespace(separation=0.0, impulse=np.array([0.0, 0.0, 1e-3]))
    far = types.SimpleNamespace(separation=1.0, impulse=np.array([0.0, 0.0, 1e-3]))
    loaded, force = loaded_points([ok, far], 100.0, 5e-4, 1e-6)
    assert len(loaded) == 1 and force == pytest.approx((0.0, 0.0, 0.1))
    nan_impulse = types.SimpleNamespace(separation=0.0, impulse=np.array([np.nan, 0.0, 0.0]))
    loaded, force = loaded_points([ok, nan_impulse], 100.0, 5e-4, 1e-6)
    assert len(loaded) == 2 and not math.isfinite(sum(force))
    nan_separation = types.SimpleNamespace(separation=math.nan, impulse=ok.impulse)
    loaded, _ = loaded_points([ok, nan_separation], 100.0, 5e-4, 1e-6)
    assert len(loaded) == 2
