"""Gel-pad / piezo-array field models (pure tensors, no simulator)."""

import pytest
import torch

from ttp_rl.envs.gel_pad import GelPadModel, PiezoArrayModel, pad_grid

SIZE, GRID = (0.0175, 0.0185), (16, 12)


def test_pad_grid_centres_are_symmetric_and_row_major():
    c = pad_grid(SIZE, GRID)
    assert c.shape == (16 * 12, 2)
    assert torch.allclose(c.mean(0), torch.zeros(2, dtype=c.dtype), atol=1e-12)
    assert c[0, 0] < c[1, 0] and c[0, 1] == c[1, 1]  # columns run along u
    assert c[12, 1] > c[0, 1]  # rows run along v


def test_zero_pressure_reads_zero():
    model = GelPadModel(size=SIZE, grid=GRID)
    out = model(torch.zeros(3, 2, *GRID))
    assert out.shape == (3, 2, *GRID) and not out.any()


def test_load_is_conserved_and_depth_follows_force():
    model = GelPadModel(size=SIZE, grid=GRID, max_depth=1.0)  # no saturation
    p = torch.zeros(1, 2, *GRID)
    p[0, 0, 8, 6] = 1e5
    d1 = model(p)
    assert torch.isclose(d1.sum(), torch.tensor(1e5 * model.scale), rtol=1e-4)
    assert not d1[0, 1].any()  # the other pad is untouched
    d2 = model(2 * p)
    assert torch.allclose(d2, 2 * d1)
    assert d1[0, 0, 8, 6] == d1[0, 0].max()  # peak at the contact


def test_saturation_and_noise_are_configurable_and_seeded():
    model = GelPadModel(size=SIZE, grid=GRID, max_depth=1e-3, noise_std=0.05)
    p = torch.full((1, 2, *GRID), 1e9)
    assert torch.all(model(p) <= 1e-3)
    z = torch.zeros(1, 2, *GRID)
    a = model(z, generator=torch.Generator().manual_seed(3))
    b = model(z, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and a.max() > 0 and a.min() >= 0


def test_piezo_reads_pressure():
    model = PiezoArrayModel(size=(0.01, 0.012), grid=(12, 8), sigma=0.0, max_pressure=1e6)
    p = torch.zeros(1, 1, 12, 8)
    p[0, 0, 3, 4] = 5e4
    assert torch.equal(model(p), p)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="grid"):
        GelPadModel(size=SIZE, grid=(0, 12))
    with pytest.raises(ValueError, match="thickness"):
        GelPadModel(size=SIZE, grid=GRID, thickness=0.0)
    model = GelPadModel(size=SIZE, grid=GRID)
    with pytest.raises(ValueError, match=r"\[\*B, P, 16, 12\]"):
        model(torch.zeros(1, 2, 12, 16))
