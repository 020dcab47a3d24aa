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


@pytest.mark.parametrize("noise_std", [0.0, 0.05])
@pytest.mark.parametrize("cls", [GelPadModel, PiezoArrayModel])
def test_numpy_read_equals_forward(cls, noise_std):
    import numpy as np

    model = cls(size=SIZE, grid=GRID, noise_std=noise_std)
    rng = np.random.default_rng(0)
    pressure = rng.random((3, 2, *GRID)) * 2e5  # float64, as the sensor builds it
    pressure[0] = 0.0
    pressure[1, 0, 3, 4] = np.nan  # NaN stays NaN (the env flags it)
    want = model(torch.from_numpy(pressure).float(), generator=torch.Generator().manual_seed(5))
    got = model.read(pressure, generator=torch.Generator().manual_seed(5))  # the same draws
    assert got.dtype == torch.float32 and got.shape == (3, 2, *GRID)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6 * model.saturation, equal_nan=True)
    valid = got[~got.isnan()]
    assert bool((valid >= 0).all()) and float(valid.max()) <= model.saturation
    with pytest.raises(ValueError, match=r"read: pressure must be \[\*B, P, 16, 12\]"):
        model.read(np.zeros((2, 16 * 12)))


def test_box_patch_weights_ramp_from_the_box_surface():
    import numpy as np

    from ttp_rl.envs.gel_pad import box_patch_weights

    x = np.linspace(-0.01, 0.01, 21)  # taxels on the z = 0 plane, 1 mm apart along x
    taxels = np.stack([x, np.zeros_like(x), np.zeros_like(x), np.ones_like(x)])[None]  # [1, 4, 21]
    half = np.array([[0.005, 0.005, 0.002]])  # a 1 x 1 x 0.4 cm box
    reach = 1e-3
    rel = np.concatenate([np.eye(3), [[0.0], [0.0], [0.002]]], 1)[None]  # top face on z = 0
    w, total = box_patch_weights(rel.copy(), half, taxels, reach)
    np.testing.assert_allclose(w[0, np.abs(x) <= 0.005 + 1e-12], 1.0)  # on the face
    assert not w[0, np.abs(x) >= 0.006 - 1e-12].any()  # a reach or more beyond its edge
    assert total == pytest.approx([float(w.sum())])
    pressed = np.concatenate([np.eye(3), [[0.0], [0.0], [0.0015]]], 1)[None]  # 0.5 mm deep
    w2, _ = box_patch_weights(pressed, half, taxels, reach)
    np.testing.assert_allclose(w2[0, 10], 1.5)  # more when penetrating
