"""The synthetic generator's hand rig, keyframe interpolation and task scripts (no renderer)."""

import numpy as np
import pytest
import torch

from ttp_rl.data.synthetic_motion import (
    HandRig,
    Keyframe,
    interpolate_keyframes,
    min_jerk,
    orientation,
)
from ttp_rl.data.synthetic_tasks import VERBS, instruction, sample_episode_spec, script_episode
from ttp_rl.hand import make_hand_model


@pytest.fixture(scope="module")
def rig():
    return HandRig(make_hand_model("right"))


def test_min_jerk_profile():
    s = np.linspace(0, 1, 11)
    y = min_jerk(s)
    assert y[0] == 0 and y[-1] == 1 and np.all(np.diff(y) >= 0)
    assert np.isclose(min_jerk(np.array([0.5]))[0], 0.5)


def test_interpolation_hits_keyframes_and_holds_ends():
    r0 = orientation((0, 1, 0), (0, 0, -1))
    r1 = orientation((1, 0, 0), (0, 0, -1))
    keys = [Keyframe(2, np.zeros(3), r0, np.zeros(5)), Keyframe(6, np.ones(3), r1, np.ones(5)),
            Keyframe(9, np.full(3, 2.0), r0, np.zeros(5))]  # fmt: skip
    pos, rot, curl = interpolate_keyframes(keys, 12)
    assert np.allclose(pos[:3], 0) and np.allclose(pos[6], 1) and np.allclose(pos[9:], 2)
    assert np.allclose(rot[6], r1) and np.allclose(rot[0], r0)
    assert np.allclose(np.einsum("tij,tkj->tik", rot, rot), np.eye(3), atol=1e-9)
    assert np.all(np.diff(pos[2:7, 0]) > 0) and np.allclose(curl[6], 1)
    with pytest.raises(ValueError, match="strictly increasing"):
        interpolate_keyframes([keys[1], keys[0]], 5)


def test_rig_places_the_wrist_and_orients_the_palm(rig):
    rot = orientation((0.0, 1.0, -0.2), (0.0, 0.0, -1.0))[None]  # fingers forward, palm down
    pos = np.array([[0.1, -0.2, 0.15]])
    verts, keypoints, params = rig.pose(pos, rot, np.zeros((1, 5)))
    assert torch.allclose(keypoints[0, 0].double(), torch.from_numpy(pos[0]), atol=1e-5)
    middle_mcp = keypoints[0, 4].double().numpy() - pos[0]
    assert middle_mcp @ rot[0, :, 0] > 0.05  # the fingers point along "forward"
    assert set(params) == {"betas", "hand_pose", "global_orient", "transl"}
    # curling moves every fingertip towards the palm side (world -z here)
    _, curled, _ = rig.pose(pos, rot, np.full((1, 5), 0.8))
    drop = (curled[0, 16:21, 2] - keypoints[0, 16:21, 2]).numpy()
    assert np.all(drop < -0.01), drop


@pytest.mark.parametrize("index", range(6))
def test_scripts_are_deterministic_and_touch_after_the_reach(rig, index):
    spec = sample_episode_spec(np.random.default_rng([0, index]))
    again = sample_episode_spec(np.random.default_rng([0, index]))
    assert spec == again and spec.verb in VERBS
    text = instruction(spec)
    assert spec.colour in text and text.split()[0] in {v.split()[0] for v in VERBS}
    motion = script_episode(spec, rig)
    assert motion.vertices.shape == (motion.num_frames, 778, 3)
    assert np.allclose(motion.object_pose[0, 2, 3], spec.shape.half_height)  # on the table
    local = torch.einsum(
        "tvc,tcd->tvd",
        motion.vertices.double() - torch.from_numpy(motion.object_pose[:, None, :3, 3]),
        torch.from_numpy(motion.object_pose[:, :3, :3]),
    )  # [T, 778, 3] in the object frame
    contact = (spec.shape.signed_distance(local) < 0.005).any(dim=1).numpy()  # [T]
    assert not contact[: spec.reach_frames].any() and contact.any()
    # the object ends on the table (released or still held after a lift)
    if spec.verb != "lift":
        assert np.isclose(motion.object_pose[-1, 2, 3], spec.shape.half_height, atol=2e-3)
