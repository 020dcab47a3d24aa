"""Hand-motion metrics of the paper's ablation tables: MPJPE, PA-MPJPE, MPJAE, PA-MPJAE.

The paper reports these four on the pre-training validation split without defining them; ttp_rl
uses the standard hand-pose definitions, stated exactly here. ``P`` below is the number of points
(21 hand keypoints: the hand model's 16 joints followed by its 5 fingertip vertices), ``J`` the
number of joints whose rotation is compared (the 15 articulated MANO joints, or 16 with the root).

- MPJPE (mean per-joint position error): ``mean_p || x_p - y_p ||_2`` over the 21 keypoints,
  averaged over every valid (sample, chunk step), in the input's length unit (the recipes report
  millimetres).
- PA-MPJPE: the same after a Procrustes (similarity) alignment of the prediction to the target for
  each (sample, step): ``x' = s R x + t`` with ``(s, R, t) = argmin sum_p || s R x_p + t - y_p ||^2``
  (Umeyama's closed form, ``det R = +1``). Scale, rotation and translation errors are removed.
- MPJAE (mean per-joint angle error): the geodesic angle ``arccos((tr(R_x^T R_y) - 1) / 2)``
  between predicted and true LOCAL joint rotations (the axis-angle ``theta`` of the unified slots),
  averaged over the 15 articulated joints, in radians.
- PA-MPJAE: the geodesic angle between GLOBAL joint orientations (each joint's rotation composed
  along the kinematic chain, root included) after rotating the prediction by the Procrustes rotation
  ``R`` found for PA-MPJPE, averaged over the 16 joints, in radians.

All functions take tensors and an optional validity mask ``valid [*B]`` (True = counted) and return
a 0-dim tensor (a masked mean): never a Python float, so they can run inside a compiled graph.
"""

from __future__ import annotations

import torch

__all__ = [
    "procrustes_align",
    "mpjpe",
    "pa_mpjpe",
    "geodesic_angle",
    "mpjae",
    "pa_mpjae",
    "masked_mean",
]


def masked_mean(values: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``values [*B]`` over the entries where ``valid [*B]`` is True (NaN if none)."""
    if valid is None:
        return values.mean()
    if valid.shape != values.shape:
        raise ValueError(f"valid mask shape {list(valid.shape)} != values shape {list(values.shape)}")
    w = valid.to(values.dtype)
    return (values * w).sum() / w.sum()


def procrustes_align(
    pred: torch.Tensor, target: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Similarity-align ``pred [*B, P, 3]`` to ``target [*B, P, 3]`` (Umeyama, 1991).

    Returns:
        ``(aligned [*B, P, 3], scale [*B], rotation [*B, 3, 3], translation [*B, 3])`` with
        ``aligned = scale * pred @ rotation^T + translation`` and ``det(rotation) = +1``.
    """
    if pred.shape != target.shape or pred.shape[-1] != 3:
        raise ValueError(
            f"procrustes_align: pred {list(pred.shape)} and target {list(target.shape)} must both be [*B, P, 3]"
        )
    mu_x = pred.mean(dim=-2, keepdim=True)  # [*B, 1, 3]
    mu_y = target.mean(dim=-2, keepdim=True)
    x = pred - mu_x
    y = target - mu_y
    var_x = (x**2).sum(dim=(-2, -1))  # [*B]
    cov = y.transpose(-1, -2) @ x  # [*B, 3, 3] = sum_p y_p x_p^T
    u, sigma, vh = torch.linalg.svd(cov)
    d = torch.sign(torch.linalg.det(u @ vh))  # [*B]: reflection fix
    ones = torch.ones_like(d)
    diag = torch.stack([ones, ones, d], dim=-1)  # [*B, 3]
    rotation = u @ torch.diag_embed(diag) @ vh  # [*B, 3, 3]
    scale = (sigma * diag).sum(-1) / var_x.clamp_min(torch.finfo(pred.dtype).tiny)
    translation = mu_y.squeeze(-2) - scale[..., None] * (rotation @ mu_x.squeeze(-2)[..., None])[..., 0]
    aligned = scale[..., None, None] * (pred @ rotation.transpose(-1, -2)) + translation[..., None, :]
    return aligned, scale, rotation, translation


def mpjpe(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Mean per-joint position error of ``pred/target [*B, P, 3]``, masked by ``valid [*B]``."""
    err = torch.linalg.vector_norm(pred - target, dim=-1).mean(-1)  # [*B]
    return masked_mean(err, valid)


def pa_mpjpe(
    pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """MPJPE after a per-sample Procrustes similarity alignment (see module docstring)."""
    aligned, *_ = procrustes_align(pred, target)
    return mpjpe(aligned, target, valid)


def geodesic_angle(rot_a: torch.Tensor, rot_b: torch.Tensor) -> torch.Tensor:
    """Angle in radians of ``rot_a^T rot_b`` for rotation matrices ``[*B, 3, 3]`` -> ``[*B]``."""
    rel = rot_a.transpose(-1, -2) @ rot_b
    cos = (rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    # acos is steep at +-1: clamp only the float rounding excess (|cos| <= 1 + eps), nothing else
    return torch.acos(cos.clamp(-1.0, 1.0))


def mpjae(
    pred_rot: torch.Tensor, target_rot: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean per-joint angle error of local rotations ``[*B, J, 3, 3]`` (radians)."""
    return masked_mean(geodesic_angle(pred_rot, target_rot).mean(-1), valid)


def pa_mpjae(
    pred_global_rot: torch.Tensor,
    target_global_rot: torch.Tensor,
    align_rotation: torch.Tensor,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Angle error of global joint orientations ``[*B, J, 3, 3]`` after the Procrustes rotation.

    ``align_rotation [*B, 3, 3]`` is the rotation returned by :func:`procrustes_align` for the same
    (sample, step); the prediction's orientations are left-multiplied by it.
    """
    aligned = align_rotation[..., None, :, :] @ pred_global_rot
    return masked_mean(geodesic_angle(aligned, target_global_rot).mean(-1), valid)
