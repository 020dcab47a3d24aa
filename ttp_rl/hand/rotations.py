"""Batched axis-angle <-> rotation-matrix conversions, numerically stable everywhere.

Axis-angle vectors ``aa`` have shape ``[*B, 3]`` (direction = axis, norm = angle in radians);
rotation matrices ``R`` have shape ``[*B, 3, 3]`` and act on column vectors (``x' = R @ x``).
Both functions are differentiable, including at the zero rotation.

>>> import torch
>>> aa = torch.tensor([0.0, 0.0, torch.pi / 2])
>>> R = axis_angle_to_matrix(aa)
>>> torch.allclose(R @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]), atol=1e-6)
True
>>> torch.allclose(matrix_to_axis_angle(R), aa, atol=1e-6)
True
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["axis_angle_to_matrix", "matrix_to_axis_angle", "skew"]

# angle^2 below which sqrt is clamped (keeps d(angle)/d(aa) finite at aa = 0; sinc(~1e-6) == 1)
_TINY_SQ = 1e-12


def skew(v: Tensor) -> Tensor:
    """The cross-product matrix ``[v]_x`` of ``v`` ``[*B, 3]``, shape ``[*B, 3, 3]``."""
    if v.shape[-1] != 3:
        raise ValueError(f"skew: expected a last dimension of 3, got shape {list(v.shape)}")
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    rows = (
        torch.stack((zero, -z, y), -1),
        torch.stack((z, zero, -x), -1),
        torch.stack((-y, x, zero), -1),
    )
    return torch.stack(rows, -2)  # [*B, 3, 3]


def axis_angle_to_matrix(aa: Tensor) -> Tensor:
    """Rodrigues' formula ``R = I + a K + b K^2`` with ``K = [aa]_x``.

    ``a = sin(t)/t`` and ``b = (1 - cos t)/t^2 = 0.5 * (sin(t/2)/(t/2))^2`` are evaluated with
    ``sinc`` so they stay accurate (and differentiable) for angles near zero, where the naive
    ``1 - cos t`` loses all float32 precision.

    Args:
        aa: axis-angle vectors ``[*B, 3]``.

    Returns:
        Rotation matrices ``[*B, 3, 3]``.
    """
    if aa.shape[-1] != 3:
        raise ValueError(f"axis_angle_to_matrix: expected shape [*B, 3], got {list(aa.shape)}")
    angle = (aa * aa).sum(-1).clamp_min(_TINY_SQ).sqrt()[..., None, None]  # [*B, 1, 1]
    a = torch.sinc(angle / torch.pi)
    b = 0.5 * torch.sinc(angle / (2 * torch.pi)) ** 2
    K = skew(aa)  # [*B, 3, 3]
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand_as(K)
    return eye + a * K + b * (K @ K)


def _matrix_to_quaternion(R: Tensor) -> Tensor:
    """Unit quaternion ``(w, x, y, z)`` ``[*B, 4]`` with ``w >= 0`` (Shepperd's method).

    All four candidate formulas are evaluated and the one built on the largest diagonal term is
    kept, so no division by a small number is ever selected; denominators are clamped so the
    discarded candidates stay finite (and cannot poison gradients with NaN).
    """
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # 4 * q_i^2 for i in (w, x, y, z); they sum to 4, so the largest is >= 1
    sq = torch.stack(
        (
            1 + m00 + m11 + m22,
            1 + m00 - m11 - m22,
            1 - m00 + m11 - m22,
            1 - m00 - m11 + m22,
        ),
        -1,
    )  # [*B, 4]
    big = sq.clamp_min(0.1).sqrt()  # 2 |q_i| (clamped for the discarded candidates)
    # candidate quaternions, each scaled by 2 |q_i| (normalised below)
    cands = torch.stack(
        (
            torch.stack((big[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01), -1),
            torch.stack((m21 - m12, big[..., 1] ** 2, m01 + m10, m02 + m20), -1),
            torch.stack((m02 - m20, m01 + m10, big[..., 2] ** 2, m12 + m21), -1),
            torch.stack((m10 - m01, m02 + m20, m12 + m21, big[..., 3] ** 2), -1),
        ),
        -2,
    )  # [*B, 4 candidates, 4]
    cands = cands / (2 * big[..., :, None])
    best = sq.argmax(-1)  # [*B]
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)  # [*B, 4], w >= 0


def matrix_to_axis_angle(R: Tensor) -> Tensor:
    """Inverse of :func:`axis_angle_to_matrix`, angle in ``[0, pi]``.

    Goes through a unit quaternion (Shepperd's method), which is stable near the zero rotation
    and near half turns, where the ``acos(trace)`` / antisymmetric-part formulas break down.
    At exactly ``pi`` the sign of the axis is arbitrary (both describe the same rotation).

    Args:
        R: rotation matrices ``[*B, 3, 3]``.

    Returns:
        Axis-angle vectors ``[*B, 3]``.
    """
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_axis_angle: expected shape [*B, 3, 3], got {list(R.shape)}")
    q = _matrix_to_quaternion(R)
    w, v = q[..., :1], q[..., 1:]
    n = v.norm(dim=-1, keepdim=True)  # sin(angle / 2)
    half = torch.atan2(n, w)  # angle / 2 in [0, pi/2]
    # angle / sin(angle/2) = 2 * half / sin(half): stable via sinc (half <= pi/2 < pi)
    scale = 2.0 / torch.sinc(half / torch.pi)
    return v * scale  # [*B, 3]
