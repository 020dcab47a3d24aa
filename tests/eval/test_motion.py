"""Motion metrics against hand computations, incl. Procrustes on a known similarity transform."""

import math

import pytest
import torch

from ttp_rl.eval import motion


def _rot_z(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_mpjpe_hand_computation():
    target = torch.zeros(1, 2, 3, dtype=torch.float64)
    pred = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    # distances 5 and 1 -> mean 3
    assert motion.mpjpe(pred, target).item() == pytest.approx(3.0)


def test_mpjpe_mask_excludes_invalid_samples():
    target = torch.zeros(2, 1, 3)
    pred = torch.stack([torch.ones(1, 3), torch.full((1, 3), 1e6)])
    valid = torch.tensor([True, False])
    assert motion.mpjpe(pred, target, valid).item() == pytest.approx(math.sqrt(3.0))


def test_procrustes_recovers_known_similarity():
    gen = torch.Generator().manual_seed(0)
    target = torch.randn(21, 3, generator=gen, dtype=torch.float64)
    rot = _rot_z(0.7) @ torch.tensor([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]], dtype=torch.float64)
    scale, shift = 2.5, torch.tensor([0.3, -1.0, 4.0], dtype=torch.float64)
    # pred = (target - shift) R / scale, i.e. target = scale * pred R^T + shift
    pred = ((target - shift) @ rot) / scale
    aligned, s, r, t = motion.procrustes_align(pred[None], target[None])
    assert torch.allclose(aligned[0], target, atol=1e-9)
    assert s.item() == pytest.approx(scale)
    assert torch.allclose(r[0], rot, atol=1e-9)
    assert torch.allclose(t[0], shift, atol=1e-9)
    assert motion.pa_mpjpe(pred[None], target[None]).item() == pytest.approx(0.0, abs=1e-9)
    assert motion.mpjpe(pred[None], target[None]).item() > 1.0


def test_procrustes_batched_matches_per_sample():
    gen = torch.Generator().manual_seed(2)
    pred = torch.randn(2, 3, 21, 3, generator=gen, dtype=torch.float64)
    target = torch.randn(2, 3, 21, 3, generator=gen, dtype=torch.float64)
    batched = motion.procrustes_align(pred, target)
    for i in range(2):
        for j in range(3):
            single = motion.procrustes_align(pred[i, j][None], target[i, j][None])
            for a, b in zip(batched, single, strict=True):
                assert torch.allclose(a[i, j], b[0])


def test_procrustes_never_reflects():
    gen = torch.Generator().manual_seed(1)
    target = torch.randn(4, 21, 3, generator=gen, dtype=torch.float64)
    mirror = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64))
    _, _, r, _ = motion.procrustes_align(target @ mirror, target)
    assert torch.allclose(torch.linalg.det(r), torch.ones(4, dtype=torch.float64))


def test_geodesic_angle_and_mpjae():
    a = torch.eye(3, dtype=torch.float64).expand(1, 2, 3, 3)
    b = torch.stack([_rot_z(0.3), _rot_z(-1.1)])[None]
    assert motion.geodesic_angle(a[0, 0], b[0, 0]).item() == pytest.approx(0.3)
    assert motion.mpjae(a, b).item() == pytest.approx((0.3 + 1.1) / 2)


def test_pa_mpjae_removes_global_rotation():
    local = torch.stack([_rot_z(0.2 * i) for i in range(16)])[None]  # [1, 16, 3, 3]
    g = _rot_z(0.9)
    pred = g.T @ local  # the prediction is the target rotated by g^T
    assert motion.pa_mpjae(pred, local, g[None]).item() == pytest.approx(0.0, abs=1e-7)
    assert motion.pa_mpjae(pred, local, torch.eye(3, dtype=torch.float64)[None]).item() == pytest.approx(0.9)


def test_shape_errors():
    with pytest.raises(ValueError, match=r"\[\*B, P, 3\]"):
        motion.procrustes_align(torch.zeros(2, 21, 3), torch.zeros(2, 20, 3))
    with pytest.raises(ValueError, match="valid mask shape"):
        motion.mpjpe(torch.zeros(2, 21, 3), torch.zeros(2, 21, 3), torch.ones(3, dtype=torch.bool))
