"""The synthetic generator's hand rig, keyframe interpolation, grasps and task scripts (no
renderer)."""

import dataclasses

import numpy as np
import pytest
import torch

from ttp_rl.data.primitives import Primitive
from ttp_rl.data.synthetic_grasps import solve_grasp, world_sd
from ttp_rl.data.synthetic_motion import (
    HandRig,
    Keyframe,
    interpolate_keyframes,
    min_jerk,
    orientation,
)
from ttp_rl.data.synthetic_scripts import script_episode
from ttp_rl.data.synthetic_tasks import VERBS, instruction, sample_episode_spec
from ttp_rl.hand import load_hand_params, make_hand_model
from ttp_rl.hand.regions import vertex_regions


@pytest.fixture(scope="module")
def rigs():
    return {side: HandRig(make_hand_model(side)) for side in ("right", "left")}


@pytest.fixture(scope="module")
def rig(rigs):
    return rigs["right"]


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
    pos, rot, curl, opp = interpolate_keyframes(keys, 12)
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


def _contact(shapes, poses, vertices) -> np.ndarray:
    """bool ``[T, 778]``: vertices within HOI-Tac's 5 mm of any object (poses ``[T, 4, 4]``)."""
    sd = None
    for shape, pose in zip(shapes, poses):
        rot = torch.from_numpy(pose[:, :3, :3])
        local = torch.einsum("tvc,tcd->tvd",
                             vertices.double() - torch.from_numpy(pose[:, None, :3, 3]), rot)
        d = shape.signed_distance(local)
        sd = d if sd is None else torch.minimum(sd, d)
    return (sd < 0.005).numpy()


@pytest.mark.parametrize("side", ["right", "left"])
def test_opposition_brings_the_thumb_to_the_fingers(rigs, side):
    rig = rigs[side]
    rot = orientation((0.0, 1.0, -0.45), (0.0, 0.0, -1.0))[None]
    curl = np.array([[0.1, 0.5, 0.5, 0.4, 0.4]])
    gaps = []
    for opp in (0.0, 1.0):
        _, kp, _ = rig.pose(np.zeros((1, 3)), rot, curl, np.array([opp]))
        k = kp[0].numpy()
        gaps.append(np.linalg.norm(k[16] - (k[17] + k[18]) / 2))  # thumb tip to index / middle
    assert gaps[1] < 0.4 * gaps[0] and gaps[1] < 0.03, gaps


def test_grasps_touch_where_their_kind_says(rig):
    regions = np.array(vertex_regions(load_hand_params("right", None)))
    cases = {"pinch": Primitive("cylinder", (0.018, 0.025)), "tripod": Primitive("box", (0.02,) * 3),
             "power": Primitive("cylinder", (0.03, 0.04)), "top": Primitive("box", (0.025,) * 3)}
    for kind, shape in cases.items():
        pose = np.eye(4)
        pose[:3, 3] = (0.05, 0.0, shape.half_height)
        g = solve_grasp(kind, rig, shape, pose, yaw=0.1)
        verts, _, _ = rig.pose(g.position[None], g.rotation[None], g.closed[None],
                               np.array([g.opposition]))
        near = world_sd([shape], [pose], verts.double())[0].numpy() < 0.005  # [778]
        touched = {p for p in ("palm", "thumb", "index", "middle", "ring", "little")
                   if (near & np.char.startswith(regions, p)).any()}
        assert float(verts[0, :, 2].min()) > 0.0, kind  # above the table
        assert "index" in touched, (kind, touched)
        if kind != "top":
            assert "thumb" in touched, (kind, touched)  # the opposed thumb closes on it
        if kind == "power":
            assert touched == {"palm", "thumb", "index", "middle", "ring", "little"}, touched


def test_a_left_episode_is_the_mirror_image_of_the_right_one(rigs):
    spec = next(s for s in (sample_episode_spec(np.random.default_rng([0, i])) for i in range(40))
                if s.side != "both")
    right = script_episode(dataclasses.replace(spec, side="right"), rigs)
    left = script_episode(dataclasses.replace(spec, side="left"), rigs)
    assert set(right.hands) == {"right"} and set(left.hands) == {"left"}
    flip = np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(left.hands["left"].keypoints.numpy(),
                               right.hands["right"].keypoints.numpy() * flip, atol=1e-4)
    np.testing.assert_allclose(left.object_pose[:, :3, 3], right.object_pose[:, :3, 3] * flip,
                               atol=1e-9)


@pytest.mark.parametrize("index", range(24))
def test_scripts_are_deterministic_and_touch_after_the_reach(rigs, index):
    spec = sample_episode_spec(np.random.default_rng([0, index]))
    again = sample_episode_spec(np.random.default_rng([0, index]))
    assert spec == again and spec.verb in VERBS
    text = instruction(spec)
    assert spec.colour in text and text.split()[0] == spec.verb and len(text.encode()) <= 62
    motion = script_episode(spec, rigs)
    assert set(motion.hands) == ({"right", "left"} if spec.side == "both" else {spec.side})
    assert np.allclose(motion.object_pose[0, 2, 3], spec.shape.half_height)  # on the table
    shapes, poses = [spec.shape], [motion.object_pose]
    if spec.target is not None:
        shapes.append(spec.target)
        poses.append(motion.target_pose)
    for side, hand in motion.hands.items():
        assert hand.vertices.shape == (motion.num_frames, 778, 3)
        assert torch.isfinite(hand.vertices).all()
        contact = _contact(shapes, poses, hand.vertices).any(axis=1)  # [T]
        assert not contact[: spec.reach_frames].any(), (spec.verb, side)
        assert contact.any(), (spec.verb, side, text)
    # the object ends on the table (released, still held after a lift, or on the target)
    if spec.verb not in ("lift", "stack", "insert", "fold"):
        assert np.isclose(motion.object_pose[-1, 2, 3], spec.shape.half_height, atol=2e-3)


def test_the_verbs_and_hands_follow_their_weights():
    specs = [sample_episode_spec(np.random.default_rng([1, i])) for i in range(600)]
    verbs = [instruction(s).split()[0] for s in specs]
    counts = {v: verbs.count(v) for v in set(verbs)}
    assert max(counts, key=counts.get) == "grasp" and len(counts) >= 12, counts
    sides = [s.side for s in specs]
    assert sides.count("right") > sides.count("left") > sides.count("both") > 0
