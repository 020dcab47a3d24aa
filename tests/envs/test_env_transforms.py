"""Unified action mapping, strided tactile history and chunk execution (simulator)."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import check_env_specs

from ttp_rl import keys

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env():
    from ttp_rl.envs.transforms import make_tactile_env

    e = make_tactile_env("TactilePlugIn-v1", history_length=3, history_stride=2)
    yield e
    e.close()


def test_transformed_env_specs(env):
    check_env_specs(env)
    assert env.action_spec.shape == (keys.ACTION_DIM,)


def test_unified_native_round_trip():
    from ttp_rl.envs.transforms import native_to_unified_action, unified_to_native_action

    g = torch.Generator().manual_seed(0)
    native = torch.rand(5, 14, generator=g)
    native[:, 10:13] = (torch.rand(5, 3, generator=g) - 0.5) * 2.0  # axis-angle, |angle| < pi
    for mode in ("pd_ee_pose", "pd_joint_pos"):
        action = unified_to_native_action(native, control_mode=mode)
        back = native_to_unified_action(action, native, control_mode=mode)
        assert torch.allclose(back, native, atol=1e-5), mode
    with pytest.raises(ValueError, match="control_mode"):
        unified_to_native_action(native, control_mode="pd_joint_vel")


def test_state_as_action_holds_the_robot(env):
    env.set_seed(0)
    td = env.reset()
    start = td[keys.STATE_KEY].clone()
    for _ in range(5):
        td = env.step(td.set(keys.ACTION_KEY, start))["next"]
    from mani_skill.utils.geometry.rotation_conversions import axis_angle_to_matrix

    emb = env.base_env.embodiment
    a, b = emb.from_unified(start), emb.from_unified(td[keys.STATE_KEY])  # [14] each
    assert (a[:10] - b[:10]).abs().max() < 5e-3  # joints, tcp position
    assert (a[13] - b[13]).abs() < 2e-2  # gripper (the plug pushes the fingers by < 1 mm)
    # the tcp points down: its axis-angle sits at angle ~pi, where (pi, 0, 0) == (-pi, 0, 0)
    assert (axis_angle_to_matrix(a[10:13]) - axis_angle_to_matrix(b[10:13])).abs().max() < 1e-2


def test_tactile_history_is_strided_and_padded(env):
    env.set_seed(0)
    td = env.reset()
    frames = [td[keys.TACTILE_KEY].clone()]
    assert td[keys.TACTILE_HISTORY_IS_PAD_KEY].tolist() == [True, True, False]
    action = td[keys.STATE_KEY].clone()
    for t in range(1, 6):
        td = env.step(td.set(keys.ACTION_KEY, action))["next"]
        frames.append(td[keys.TACTILE_KEY].clone())
        hist, pad = td[keys.TACTILE_HISTORY_KEY], td[keys.TACTILE_HISTORY_IS_PAD_KEY]
        assert hist.shape == (3, keys.NUM_HANDS, keys.NUM_TAXELS)
        for j, back in enumerate((4, 2, 0)):  # L=3, d=2: [o_{t-4}, o_{t-2}, o_t]
            assert torch.equal(hist[j], frames[max(t - back, 0)])
            assert bool(pad[j]) == (t - back < 0)


class _ChunkActor(TensorDictModuleBase):
    """Writes a K-step chunk: hold the arm, gripper opening k / 10 at chunk step k."""

    def __init__(self, env, k: int):
        super().__init__()
        self.in_keys, self.out_keys = [keys.STATE_KEY], [keys.ACTION_CHUNK_KEY]
        emb = env.base_env.embodiment
        self.grip = int(emb.unified_index()[emb.field_slice("gripper")][0])
        self.k, self.calls = k, 0

    def forward(self, td: TensorDict) -> TensorDict:
        self.calls += 1
        state = td[keys.STATE_KEY]
        chunk = state.unsqueeze(-2).expand(*state.shape[:-1], self.k, state.shape[-1]).clone()
        chunk[..., self.grip] = torch.arange(self.k, dtype=state.dtype) / 10
        return td.set(keys.ACTION_CHUNK_KEY, chunk)


def test_chunk_execution(env):
    from ttp_rl.envs.transforms import chunked_policy

    actor = _ChunkActor(env, k=4)
    policy = chunked_policy(actor, n_steps=4)
    env.set_seed(0)
    td = env.rollout(8, policy=policy, break_when_any_done=False)
    openings = td[keys.ACTION_KEY][:, actor.grip]
    assert torch.allclose(openings, torch.tensor([0.0, 0.1, 0.2, 0.3] * 2))
    assert actor.calls == 2  # one actor call per chunk
    replan = chunked_policy(_ChunkActor(env, k=4), n_steps=4, replan_interval=2)
    td = env.rollout(6, policy=replan, break_when_any_done=False)
    assert torch.allclose(td[keys.ACTION_KEY][:, actor.grip], torch.tensor([0.0, 0.1] * 3))
