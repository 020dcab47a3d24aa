"""Analytic primitive signed distances agree with trimesh's on the tessellated shapes."""

import math

import pytest
import torch

from ttp_rl.data.hoi_tac import trimesh_signed_distance
from ttp_rl.data.primitives import Primitive, invert_pose, transform_points

SHAPES = [
    Primitive("box", (0.03, 0.05, 0.04)),
    Primitive("sphere", (0.04,)),
    Primitive("cylinder", (0.035, 0.05)),
    Primitive("capsule", (0.03, 0.04)),
]


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: s.kind)
def test_analytic_matches_trimesh(shape):
    gen = torch.Generator().manual_seed(0)
    pts = (torch.rand(400, 3, generator=gen, dtype=torch.float64) - 0.5) * 0.2  # [400, 3]
    analytic = shape.signed_distance(pts)
    mesh = trimesh_signed_distance(shape.to_trimesh(resolution=96), pts)
    # the tessellation of curved surfaces moves the surface by < 1 mm at this resolution
    tol = 1e-9 if shape.kind == "box" else 1e-3
    assert torch.allclose(analytic, mesh, atol=tol), (analytic - mesh).abs().max()
    # signs agree: inside negative, outside positive
    assert bool(((analytic < -tol) <= (mesh < 0)).all())


def test_known_values():
    box = Primitive("box", (0.1, 0.2, 0.3))
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.2, 0.3, 0.0]])
    d = box.signed_distance(pts)
    assert torch.allclose(d, torch.tensor([-0.1, 0.1, math.hypot(0.1, 0.1)]))
    cap = Primitive("capsule", (0.05, 0.1))
    d = cap.signed_distance(torch.tensor([[0.0, 0.0, 0.2], [0.1, 0.0, 0.05]]))
    assert torch.allclose(d, torch.tensor([0.05, 0.05]))
    cyl = Primitive("cylinder", (0.05, 0.1))
    d = cyl.signed_distance(torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.15], [0.08, 0.0, 0.14]]))
    assert torch.allclose(d, torch.tensor([-0.05, 0.05, 0.05]))
    assert cap.half_height == pytest.approx(0.15) and box.half_height == pytest.approx(0.3)


def test_bad_primitives_raise():
    with pytest.raises(ValueError, match="'cone'"):
        Primitive("cone", (1.0,))
    with pytest.raises(ValueError, match="positive"):
        Primitive("box", (0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="2 positive"):
        Primitive("capsule", (0.1,))


def test_pose_helpers_roundtrip():
    gen = torch.Generator().manual_seed(1)
    q, _ = torch.linalg.qr(torch.randn(5, 3, 3, generator=gen))
    q = q * torch.linalg.det(q).sign()[:, None, None]  # proper rotations
    pose = torch.eye(4).repeat(5, 1, 1)
    pose[:, :3, :3] = q
    pose[:, :3, 3] = torch.randn(5, 3, generator=gen)
    pts = torch.randn(5, 7, 3, generator=gen)
    back = transform_points(invert_pose(pose), transform_points(pose, pts))
    assert torch.allclose(back, pts, atol=1e-5)
    assert torch.allclose(invert_pose(pose) @ pose, torch.eye(4).expand(5, 4, 4), atol=1e-5)
