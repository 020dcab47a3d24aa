import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from ttp_rl.hand.rotations import axis_angle_to_matrix, matrix_to_axis_angle

unit = st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 3).filter(
    lambda v: sum(x * x for x in v) > 1e-4
)


def _aa(axis, angle):
    a = torch.tensor(axis, dtype=torch.float64)
    return a / a.norm() * angle


@given(axis=unit, angle=st.floats(0.0, math.pi - 1e-3))
def test_axis_angle_round_trip(axis, angle):
    aa = _aa(axis, angle)
    back = matrix_to_axis_angle(axis_angle_to_matrix(aa))
    torch.testing.assert_close(back, aa, atol=1e-9, rtol=0)


@given(axis=unit, angle=st.floats(-3 * math.pi, 3 * math.pi))
def test_matrix_round_trip_any_angle(axis, angle):
    R = axis_angle_to_matrix(_aa(axis, angle))
    torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=R.dtype), atol=1e-12, rtol=0)
    assert torch.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    back = matrix_to_axis_angle(R)
    assert back.norm() <= math.pi + 1e-9
    torch.testing.assert_close(axis_angle_to_matrix(back), R, atol=1e-9, rtol=0)


@given(axis=unit, eps=st.floats(0.0, 1e-3))
def test_near_pi_is_stable(axis, eps):
    R = axis_angle_to_matrix(_aa(axis, math.pi - eps).float())
    back = matrix_to_axis_angle(R)
    assert back.norm().item() == pytest.approx(math.pi - eps, abs=2e-3)
    torch.testing.assert_close(axis_angle_to_matrix(back), R, atol=2e-6, rtol=0)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-6, 1e-4])
def test_near_zero_is_accurate_and_differentiable(angle):
    aa = torch.tensor([0.3, -0.5, 0.8]) / math.sqrt(0.98) * angle
    aa.requires_grad_(True)
    R = axis_angle_to_matrix(aa)
    # first order: R = I + [aa]_x
    x, y, z = aa.detach().tolist()
    expected = torch.eye(3) + torch.tensor([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    torch.testing.assert_close(R, expected, atol=1e-7, rtol=0)
    R.sum().backward()
    assert torch.isfinite(aa.grad).all()
    M = axis_angle_to_matrix(aa.detach()).requires_grad_(True)
    back = matrix_to_axis_angle(M)
    torch.testing.assert_close(back, aa.detach(), atol=1e-7, rtol=0)
    back.sum().backward()
    assert torch.isfinite(M.grad).all()


def test_known_rotation_and_batching():
    aa = torch.zeros(2, 3, 3)
    aa[..., 2] = math.pi / 2
    R = axis_angle_to_matrix(aa)
    assert R.shape == (2, 3, 3, 3)
    torch.testing.assert_close(R[1, 2] @ torch.tensor([1.0, 0, 0]), torch.tensor([0, 1.0, 0]))
    assert matrix_to_axis_angle(R).shape == (2, 3, 3)


def test_bad_shapes_raise():
    with pytest.raises(
        ValueError, match=r"axis_angle_to_matrix: expected shape \[\*B, 3\], got \[4\]"
    ):
        axis_angle_to_matrix(torch.zeros(4))
    with pytest.raises(ValueError, match=r"expected shape \[\*B, 3, 3\], got \[3, 4\]"):
        matrix_to_axis_angle(torch.zeros(3, 4))
