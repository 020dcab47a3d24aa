import dataclasses
import math

import pytest
import torch

from ttp_rl.hand import OPENPOSE_ORDER, HandModel, axis_angle_to_matrix, mirror_hand_params
from ttp_rl.hand.params import FINGER_JOINTS


def _zeros(*batch):
    return torch.zeros(*batch, 10), torch.zeros(*batch, 45)


def test_rest_pose_reproduces_template(flat_model, right_params):
    out = flat_model(*_zeros(1))
    torch.testing.assert_close(out.vertices[0], right_params.v_template, atol=1e-7, rtol=0)
    rest_joints = right_params.J_regressor @ right_params.v_template
    torch.testing.assert_close(out.joints[0, :16], rest_joints, atol=1e-7, rtol=0)
    torch.testing.assert_close(
        out.joint_transforms[0], torch.eye(4).expand(16, 4, 4), atol=1e-7, rtol=0
    )


def test_hands_mean_semantics(right_params, flat_model):
    model = HandModel(right_params)  # flat_hand_mean=False: zero pose is the mean pose
    betas, pose = _zeros(2)
    out = model(betas, pose)
    ref = flat_model(betas, pose + right_params.hands_mean)
    torch.testing.assert_close(out.vertices, ref.vertices)
    assert (out.vertices - right_params.v_template).abs().max() > 1e-3  # mean hand is curled


def test_index_mcp_rotation_moves_only_the_index(flat_model, right_params):
    betas, pose = _zeros(1)
    mcp = FINGER_JOINTS["index"][0]
    pose[0, 3 * (mcp - 1) + 2] = math.pi / 2  # 90 degrees about +z: flexion of the index
    out = flat_model(betas, pose)
    v0 = right_params.v_template
    J = right_params.J_regressor @ v0
    w_index = right_params.weights[:, list(FINGER_JOINTS["index"])].sum(1)
    still = w_index == 0
    rigid = (w_index - 1).abs() < 1e-6
    assert still.sum() > 500 and rigid.sum() > 60
    torch.testing.assert_close(out.vertices[0, still], v0[still], atol=1e-7, rtol=0)
    R = axis_angle_to_matrix(pose[0, 3 * (mcp - 1) : 3 * mcp])
    expected = (v0[rigid] - J[mcp]) @ R.T + J[mcp]
    torch.testing.assert_close(out.vertices[0, rigid], expected, atol=1e-6, rtol=0)
    # the index tip went from "along +x" to "along +y" (towards the palm)
    tip = out.joints[0, 17] - J[mcp]
    assert tip[1] > 0.08 and abs(tip[0]) < 0.01
    # joints not downstream of the index MCP do not move
    others = [j for j in range(16) if j not in FINGER_JOINTS["index"][1:]]
    torch.testing.assert_close(out.joints[0, others], J[others], atol=1e-7, rtol=0)


def test_global_orient_and_transl_are_rigid(flat_model, right_params):
    torch.manual_seed(0)
    betas, pose = torch.randn(3, 10), 0.3 * torch.randn(3, 45)
    orient, transl = torch.randn(3, 3), torch.randn(3, 3)
    base = flat_model(betas, pose)
    moved = flat_model(betas, pose, global_orient=orient, transl=transl)
    R = axis_angle_to_matrix(orient)  # [3, 3, 3]
    root = base.joints[:, :1]  # rotation is about the wrist joint
    for key in ("vertices", "joints"):
        exp = (getattr(base, key) - root) @ R.transpose(-1, -2) + root + transl[:, None]
        torch.testing.assert_close(getattr(moved, key), exp, atol=1e-5, rtol=0)


def test_joints_are_16_regressed_plus_5_tips(flat_model, right_params):
    torch.manual_seed(1)
    out = flat_model(torch.randn(2, 10), 0.5 * torch.randn(2, 45))
    assert out.joints.shape == (2, 21, 3)
    torch.testing.assert_close(out.joints[:, 16:], out.vertices[:, right_params.tip_vertex_ids])
    # the joint transforms carry each shaped rest joint to its posed position
    betas = torch.randn(2, 10)
    out = flat_model(betas, 0.5 * torch.randn(2, 45))
    v_shaped = right_params.v_template + torch.einsum("vck,bk->bvc", right_params.shapedirs, betas)
    rest = torch.einsum("jv,bvc->bjc", right_params.J_regressor, v_shaped)
    posed = (out.joint_transforms[..., :3, :3] @ rest[..., None])[..., 0]
    posed = posed + out.joint_transforms[..., :3, 3]
    torch.testing.assert_close(posed, out.joints[:, :16], atol=1e-6, rtol=0)


def test_openpose_order_is_a_permutation():
    assert sorted(OPENPOSE_ORDER) == list(range(21))
    assert OPENPOSE_ORDER[:5] == (0, 13, 14, 15, 16) and OPENPOSE_ORDER[-1] == 20


def test_two_batch_dims_match_single_calls(flat_model):
    torch.manual_seed(2)
    betas, pose = torch.randn(2, 3, 10), 0.4 * torch.randn(2, 3, 45)
    orient, transl = torch.randn(2, 3, 3), torch.randn(2, 3, 3)
    out = flat_model(betas, pose, orient, transl)
    assert out.vertices.shape == (2, 3, 778, 3) and out.joint_transforms.shape == (2, 3, 16, 4, 4)
    single = flat_model(betas[1, 2], pose[1, 2], orient[1, 2], transl[1, 2])  # unbatched
    torch.testing.assert_close(out.vertices[1, 2], single.vertices, atol=1e-6, rtol=0)


def test_pca_pose(right_params, flat_model):
    torch.manual_seed(3)
    coeffs = torch.randn(4, 6)
    betas = torch.zeros(4, 10)
    out = flat_model(betas, coeffs, pose_is_pca=True)
    ref = flat_model(betas, coeffs @ right_params.hands_components[:6])
    torch.testing.assert_close(out.vertices, ref.vertices)


def test_gradients_flow(flat_model):
    betas = torch.zeros(2, 10, requires_grad=True)
    pose = torch.zeros(2, 45, requires_grad=True)
    orient = torch.zeros(2, 3, requires_grad=True)
    out = flat_model(betas, pose, orient)
    (out.vertices.square().sum() + out.joints[:, 16:].sum()).backward()
    for g in (betas.grad, pose.grad, orient.grad):
        assert torch.isfinite(g).all() and g.abs().sum() > 0


def test_left_is_the_mirror_of_right(right_params, left_params):
    torch.manual_seed(4)
    betas, pose = torch.randn(3, 10), 0.4 * torch.randn(3, 45)
    sign = torch.tensor([1.0, -1.0, -1.0])
    for flat in (True, False):
        right = HandModel(right_params, flat_hand_mean=flat)(betas, pose)
        left = HandModel(left_params, flat_hand_mean=flat)(
            betas, (pose.view(3, 15, 3) * sign).flatten(1)
        )
        mirror = torch.tensor([-1.0, 1.0, 1.0])
        torch.testing.assert_close(left.vertices, right.vertices * mirror, atol=1e-6, rtol=0)
        torch.testing.assert_close(left.joints, right.joints * mirror, atol=1e-6, rtol=0)


def test_bad_inputs_raise(flat_model):
    betas, pose = _zeros(2)
    with pytest.raises(ValueError, match=r"'betas' has shape \[2, 9\], expected \[\*B, 10\]"):
        flat_model(torch.zeros(2, 9), pose)
    with pytest.raises(ValueError, match=r"'hand_pose' has shape \[2, 48\], expected \[\*B, 45\]"):
        flat_model(betas, torch.zeros(2, 48))
    bad = pose.clone()
    bad[1, 7] = float("nan")
    with pytest.raises(ValueError, match=r"'hand_pose' contains NaN or inf"):
        flat_model(betas, bad)
    with pytest.raises(ValueError, match=r"'transl' has batch shape \[3\], expected \[2\]"):
        flat_model(betas, pose, transl=torch.zeros(3, 3))
    with pytest.raises(ValueError, match=r"'hand_pose' has shape \[2, 46\]"):
        flat_model(betas, torch.zeros(2, 46), pose_is_pca=True)
    with pytest.raises(TypeError, match=r"'global_orient' must be a torch.Tensor"):
        flat_model(betas, pose, global_orient=[0.0, 0.0, 0.0])


def _with_random_posedirs(params):
    g = torch.Generator().manual_seed(5)
    return dataclasses.replace(params, posedirs=1e-3 * torch.randn(778, 3, 135, generator=g))


def test_posedirs_follow_manos_pose_feature(right_params):
    params = _with_random_posedirs(right_params)
    model = HandModel(params, flat_hand_mean=True)
    betas, pose = _zeros(1)
    torch.testing.assert_close(model(betas, pose).vertices[0], params.v_template)  # R - I = 0
    pose[0, 3 * 4 : 3 * 5] = torch.tensor([0.2, -0.4, 0.9])  # joint 5 (middle2) only
    out = model(betas, pose)
    feature = torch.zeros(15, 3, 3)
    feature[4] = axis_angle_to_matrix(pose[0, 12:15]) - torch.eye(3)
    expected = params.v_template + params.posedirs @ feature.flatten()
    palm = params.weights[:, 0] == 1  # root-only vertices: identity transform
    assert palm.sum() > 100
    torch.testing.assert_close(out.vertices[0, palm], expected[palm], atol=1e-7, rtol=0)


def test_mirror_maps_posedirs_consistently(right_params):
    right = _with_random_posedirs(right_params)
    left = mirror_hand_params(right)
    torch.manual_seed(6)
    betas, pose = torch.randn(2, 10), 0.5 * torch.randn(2, 45)
    sign = torch.tensor([1.0, -1.0, -1.0]).repeat(15)
    r = HandModel(right)(betas, pose)
    l_out = HandModel(left)(betas, pose * sign)
    mirror = torch.tensor([-1.0, 1.0, 1.0])
    torch.testing.assert_close(l_out.vertices, r.vertices * mirror, atol=1e-6, rtol=0)
