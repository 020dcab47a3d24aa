"""MANO's linear blend skinning, batched, in torch.

``HandModel`` is a pure tensor-in / tensor-out ``nn.Module`` built from a :class:`HandParams`
(bind it to tensordict keys with ``tensordict.nn.TensorDictModule`` at the edge).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from ttp_rl.hand.params import NUM_BETAS, NUM_JOINTS, NUM_POSE, HandParams
from ttp_rl.hand.rotations import axis_angle_to_matrix

__all__ = ["HandModel", "HandOutput", "OPENPOSE_ORDER"]

#: Indices into the 21 :data:`~ttp_rl.hand.params.KEYPOINT_NAMES` (16 MANO joints, then the 5
#: tips) giving the common OpenPose / FreiHAND order: wrist, then thumb, index, middle, ring,
#: little, each from base to tip (``joints[..., OPENPOSE_ORDER, :]``).
OPENPOSE_ORDER: tuple[int, ...] = (
    0,
    13, 14, 15, 16,  # thumb
    1, 2, 3, 17,  # index
    4, 5, 6, 18,  # middle
    10, 11, 12, 19,  # ring
    7, 8, 9, 20,  # little
)  # fmt: skip


class HandOutput(NamedTuple):
    """Result of :meth:`HandModel.forward`.

    Attributes:
        vertices: posed mesh ``[*B, 778, 3]``.
        joints: 21 keypoints ``[*B, 21, 3]``: the 16 MANO joints, then the tips
            (thumb, index, middle, ring, little); see :data:`OPENPOSE_ORDER`.
        joint_transforms: skinning transforms ``[*B, 16, 4, 4]``: ``T_j`` maps a point of the
            shaped rest hand rigidly attached to joint ``j`` to its posed position (global
            orientation and translation included). Its rotation block is joint ``j``'s world
            orientation; its translation is ``posed_joint_j - R_j @ rest_joint_j``.
    """

    vertices: Tensor
    joints: Tensor
    joint_transforms: Tensor


class HandModel(nn.Module):
    """MANO forward model: shape and pose parameters to a posed mesh and keypoints.

    Exactly MANO's math: ``v_shaped = v_template + shapedirs . beta``;
    ``J = J_regressor . v_shaped``; pose feature ``(R(theta_i) - I)`` of joints 1..15 flattened
    to 135; ``v_posed = v_shaped + posedirs . posefeat``; forward kinematics along ``parents``
    (root rotated by ``global_orient`` about the wrist joint); linear blend skinning with
    ``weights``; then ``transl`` is added.

    Args:
        params: the hand's arrays (validated here); they become buffers.

    Keyword Args:
        flat_hand_mean: if ``False`` (MANO's default) ``hands_mean`` is added to ``hand_pose``,
            so a zero pose is MANO's relaxed mean hand; if ``True`` a zero pose is the flat
            template hand.
        check_finite: raise on NaN/inf inputs. This reads a flag back from the device (a host
            sync); turn it off in compiled or latency-critical loops.

    Examples:
        >>> import torch
        >>> from ttp_rl.hand import load_standin_hand
        >>> model = HandModel(load_standin_hand("right"))
        >>> out = model(betas=torch.zeros(4, 10), hand_pose=torch.zeros(4, 45))
        >>> out.vertices.shape, out.joints.shape, out.joint_transforms.shape
        (torch.Size([4, 778, 3]), torch.Size([4, 21, 3]), torch.Size([4, 16, 4, 4]))
    """

    def __init__(
        self, params: HandParams, *, flat_hand_mean: bool = False, check_finite: bool = True
    ) -> None:
        super().__init__()
        params.validate()
        self.side, self.name = params.side, params.name
        self.flat_hand_mean = flat_hand_mean
        self.check_finite = check_finite
        for key, value in params.tensors().items():
            self.register_buffer(key, value.clone())
        self._parents: list[int] = params.parents.tolist()

    # -- input checks (shapes are free; finiteness is one host sync) --------------------------
    def _check(self, name: str, value: Tensor | None, dims: tuple[int, ...], batch) -> None:
        if value is None:
            return
        if not isinstance(value, Tensor):
            raise TypeError(f"HandModel: {name!r} must be a torch.Tensor, got {type(value)}")
        if value.ndim < 1 or value.shape[-1] not in dims:
            raise ValueError(
                f"HandModel({self.name}, {self.side}): {name!r} has shape {list(value.shape)}, "
                f"expected [*B, {' or '.join(map(str, dims))}]"
            )
        if batch is not None and value.shape[:-1] != batch:
            raise ValueError(
                f"HandModel({self.name}, {self.side}): {name!r} has batch shape "
                f"{list(value.shape[:-1])}, expected {list(batch)} (the batch shape of 'betas')"
            )
        if self.check_finite and not bool(torch.isfinite(value).all()):
            raise ValueError(
                f"HandModel({self.name}, {self.side}): {name!r} contains NaN or inf values"
            )

    def forward(
        self,
        betas: Tensor,
        hand_pose: Tensor,
        global_orient: Tensor | None = None,
        transl: Tensor | None = None,
        pose_is_pca: bool = False,
    ) -> HandOutput:
        """Pose the hand.

        Args:
            betas: shape coefficients ``[*B, 10]``.
            hand_pose: axis-angle of joints 1..15 ``[*B, 45]`` (flat, MANO joint order), or,
                when ``pose_is_pca``, PCA coefficients ``[*B, n]`` with ``n <= 45`` on
                ``hands_components[:n]``.
            global_orient: axis-angle of the root (wrist) ``[*B, 3]``; ``None`` is identity.
            transl: translation ``[*B, 3]`` added to every output point; ``None`` is zero.
            pose_is_pca: interpret ``hand_pose`` as PCA coefficients.

        Returns:
            :class:`HandOutput` with ``vertices [*B, 778, 3]``, ``joints [*B, 21, 3]``,
            ``joint_transforms [*B, 16, 4, 4]``.
        """
        self._check("betas", betas, (NUM_BETAS,), None)
        batch = betas.shape[:-1]
        pose_dims = tuple(range(1, NUM_POSE + 1)) if pose_is_pca else (NUM_POSE,)
        self._check("hand_pose", hand_pose, pose_dims, batch)
        self._check("global_orient", global_orient, (3,), batch)
        self._check("transl", transl, (3,), batch)
        dtype = self.v_template.dtype

        if pose_is_pca:
            hand_pose = hand_pose @ self.hands_components[: hand_pose.shape[-1]]  # [*B, 45]
        if not self.flat_hand_mean:
            hand_pose = hand_pose + self.hands_mean
        if global_orient is None:
            global_orient = betas.new_zeros(*batch, 3)
        full_pose = torch.cat((global_orient, hand_pose), -1).unflatten(-1, (NUM_JOINTS, 3))
        rot = axis_angle_to_matrix(full_pose.to(dtype))  # [*B, 16, 3, 3]

        # shape and pose blend shapes
        v_shaped = self.v_template + torch.einsum("vck,...k->...vc", self.shapedirs, betas)
        rest_joints = torch.einsum("jv,...vc->...jc", self.J_regressor, v_shaped)  # [*B, 16, 3]
        eye = torch.eye(3, dtype=dtype, device=rot.device)
        pose_feature = (rot[..., 1:, :, :] - eye).flatten(-3)  # [*B, 135]
        v_posed = v_shaped + torch.einsum("vck,...k->...vc", self.posedirs, pose_feature)

        # forward kinematics: world rotation and position of each joint
        world_rot: list[Tensor] = [rot[..., 0, :, :]]
        world_pos: list[Tensor] = [rest_joints[..., 0, :]]
        for j in range(1, NUM_JOINTS):
            p = self._parents[j]
            offset = rest_joints[..., j, :] - rest_joints[..., p, :]  # [*B, 3]
            world_pos.append(world_pos[p] + (world_rot[p] @ offset[..., None])[..., 0])
            world_rot.append(world_rot[p] @ rot[..., j, :, :])
        R = torch.stack(world_rot, -3)  # [*B, 16, 3, 3]
        posed_joints = torch.stack(world_pos, -2)  # [*B, 16, 3]
        if transl is not None:
            posed_joints = posed_joints + transl[..., None, :]
        # skinning transforms T_j = [R_j | posed_j - R_j rest_j]
        t = posed_joints - (R @ rest_joints[..., None])[..., 0]  # [*B, 16, 3]
        transforms = torch.cat((R, t[..., None]), -1)  # [*B, 16, 3, 4]
        bottom = torch.tensor([0, 0, 0, 1], dtype=dtype, device=rot.device)
        bottom = bottom.expand(*transforms.shape[:-2], 1, 4)
        transforms = torch.cat((transforms, bottom), -2)  # [*B, 16, 4, 4]

        # linear blend skinning: blend the 3x4 transforms per vertex, then apply
        blended = torch.einsum("vj,...jab->...vab", self.weights, transforms[..., :3, :])
        vertices = (blended[..., :3] @ v_posed[..., None])[..., 0] + blended[..., 3]  # [*B, 778, 3]

        tips = vertices[..., self.tip_vertex_ids, :]  # [*B, 5, 3]
        joints = torch.cat((posed_joints, tips), -2)  # [*B, 21, 3]
        return HandOutput(vertices=vertices, joints=joints, joint_transforms=transforms)

    def extra_repr(self) -> str:
        return f"name={self.name!r}, side={self.side!r}, flat_hand_mean={self.flat_hand_mean}"
