"""Tests for the robot sensor projectors and their registry (ttp_rl.spaces.tactile_robot)."""

from __future__ import annotations

import pytest
import torch

from ttp_rl.spaces.tactile_grid import grid_to_taxel_weights
from ttp_rl.spaces.tactile_robot import (
    INSPIRE_GRIDS,
    INSPIRE_NUM_CELLS,
    TACTILE_PROJECTORS,
    FingertipForceProjector,
    GripperPadProjector,
    InspirePiezoProjector,
    NoTactileSensor,
    make_tactile_projector,
)
from ttp_rl.spaces.taxels import REGION_NAMES, load_taxel_layout


@pytest.fixture(scope="module")
def layout():
    return load_taxel_layout("v1", side="right")


def _regions(layout, values: torch.Tensor) -> set[str]:
    return {layout.region_names[int(r)] for r in layout.taxel_region[values > 0]}


def _zero_grids(batch=(2,)) -> dict[str, torch.Tensor]:
    return {n: torch.zeros(*batch, r, c) for n, (r, c, _) in INSPIRE_GRIDS.items()}


# -- grids ------------------------------------------------------------------------------------
def test_inspire_cell_count_and_coverage(layout):
    assert INSPIRE_NUM_CELLS == 1062
    proj = InspirePiezoProjector(layout)
    assert proj.available and bool(proj.coverage.all())  # every region is mapped
    covered = {r for _, _, regions in INSPIRE_GRIDS.values() for r in regions}
    assert covered == set(REGION_NAMES)


def test_grid_weights_are_area_means_covering_every_taxel(layout):
    for name, (rows, cols, regions) in INSPIRE_GRIDS.items():
        index, w = grid_to_taxel_weights(layout, regions, rows, cols)
        assert index.numel() == int(layout.region_mask(regions).sum()), name
        torch.testing.assert_close(w.sum(-1), torch.ones(index.numel()))
        assert bool((w >= 0).all())
        # every cell reaches some taxel
        assert bool((w.sum(0) > 0).all()) or rows * cols > index.numel(), name


def test_inspire_uniform_reading_is_preserved(layout):
    proj = InspirePiezoProjector(layout, full_scale=100.0)
    grids = {n: torch.full_like(g, 40.0) for n, g in _zero_grids().items()}
    out = proj(grids)
    assert out.shape == (2, 351)
    torch.testing.assert_close(out, torch.full((2, 351), 0.4))


def test_inspire_single_cell_on_index_tip_is_local(layout):
    proj = InspirePiezoProjector(layout)
    grids = _zero_grids()
    grids["index_tip"][1, 1, 1] = 4095.0
    out = proj(grids)
    assert not out[0].any()
    assert _regions(layout, out[1]) == {"index_tip"}
    assert float(out[1].max()) <= 1.0
    # mass: taxel weights of one cell sum to what the cell gives out
    index, w = grid_to_taxel_weights(layout, ("index_tip",), 3, 3)
    assert float(out[1].sum()) == pytest.approx(float(w[:, 4].sum()))


def test_inspire_flat_equals_dict(layout):
    proj = InspirePiezoProjector(layout)
    flat = torch.rand(3, INSPIRE_NUM_CELLS) * 4095
    grids = proj.split_flat(flat)
    assert list(grids) == list(INSPIRE_GRIDS)
    torch.testing.assert_close(proj(flat), proj(grids))
    # the flat order is INSPIRE_GRIDS' order, each grid row-major
    torch.testing.assert_close(grids["little_tip"].flatten(-2), flat[:, :9])
    torch.testing.assert_close(grids["palm"].flatten(-2), flat[:, -112:])


def test_inspire_bad_input(layout):
    proj = InspirePiezoProjector(layout)
    grids = _zero_grids()
    grids["palm"][0, 0, 0] = 5000.0
    with pytest.raises(
        ValueError, match=r"reading\['palm'\]: values must be in \[0.0, 4095.0\], got 5000.0"
    ):
        proj(grids)
    grids = _zero_grids()
    del grids["thumb_pad"]
    with pytest.raises(ValueError, match=r"missing grids \['thumb_pad'\]"):
        proj(grids)
    grids = _zero_grids()
    grids["index_nail"] = torch.zeros(2, 8, 12)
    with pytest.raises(ValueError, match=r"reading\['index_nail'\]: expected shape \[\*B, 12, 8\]"):
        proj(grids)
    with pytest.raises(ValueError, match=r"reading: expected shape \[\*B, 1062\]"):
        proj(torch.zeros(2, 1000))
    with pytest.raises(ValueError, match=r"non-finite value nan"):
        proj(torch.full((1, 1062), float("nan")))


# -- fingertip forces ----------------------------------------------------------------------------
def test_fingertip_force_is_local_and_saturated(layout):
    names = ("index", "middle", "ring", "thumb")
    proj = FingertipForceProjector(layout, finger_names=names, force_ref=5.0)
    forces = torch.zeros(2, 4, 3)
    forces[1, 0] = torch.tensor([3.0, -2.0, -5.0])  # index: normal (z) 5 N
    out = proj(forces)
    assert not out[0].any()
    assert _regions(layout, out[1]) <= {"index_distal", "index_tip"}
    assert float(out[1].max()) <= 1 - torch.exp(torch.tensor(-1.0)).item() + 1e-6
    assert float(out[1].max()) > 0.5
    # tangential components are ignored; total is the saturated force times the kernel sum
    tangential = torch.zeros(1, 4, 3)
    tangential[0, 0, :2] = 10.0
    assert not proj(tangential).any()
    assert float(out[1].sum()) == pytest.approx(
        float((1 - torch.exp(torch.tensor(-1.0))) * proj.kernels[0].sum())
    )
    assert int(proj.coverage.sum()) == sum(
        int(layout.region_mask((f"{f}_distal", f"{f}_tip")).sum()) for f in names
    )


def test_fingertip_bad_input(layout):
    proj = FingertipForceProjector(layout, finger_names=("index", "thumb"))
    with pytest.raises(ValueError, match=r"forces: expected shape \[\*B, 2, 3\]"):
        proj(torch.zeros(4, 3, 3))
    with pytest.raises(KeyError, match=r"unknown regions \['pinky_distal', 'pinky_tip'\]"):
        FingertipForceProjector(layout, finger_names=("pinky",))
    with pytest.raises(ValueError, match=r"normal_axis must be 0, 1 or 2, got 3"):
        FingertipForceProjector(layout, finger_names=("index",), normal_axis=3)


# -- gripper pads --------------------------------------------------------------------------------
def test_gripper_pads_map_to_thumb_and_index(layout):
    proj = GripperPadProjector(layout, pad_shape=(16, 12), depth_ref=1e-3)
    field = torch.zeros(3, 2, 16, 12)
    field[1, 0] = 1e-3  # left pad pressed uniformly
    field[2, 1, 8, 6] = 2e-3  # one cell of the right pad
    out = proj(field)
    assert out.shape == (3, 351)
    assert not out[0].any()
    assert _regions(layout, out[1]) == {"thumb_distal", "thumb_tip"}
    left = layout.region_mask(("thumb_distal", "thumb_tip"))
    torch.testing.assert_close(
        out[1, left], torch.full((int(left.sum()),), 1 - torch.exp(torch.tensor(-1.0)).item())
    )
    assert _regions(layout, out[2]) <= {"index_distal", "index_tip"} and out[2].any()
    assert bool((proj.coverage == (left | layout.region_mask(("index_distal", "index_tip")))).all())


def test_gripper_bad_input(layout):
    proj = GripperPadProjector(layout, pad_shape=(4, 4))
    with pytest.raises(ValueError, match=r"indentation: values must be >= 0.0, got -0.001"):
        proj(torch.full((1, 2, 4, 4), -1e-3))
    with pytest.raises(ValueError, match=r"indentation: expected shape \[\*B, 2, 4, 4\]"):
        proj(torch.zeros(1, 3, 4, 4))


# -- registry ----------------------------------------------------------------------------------
def test_registry(layout):
    assert set(TACTILE_PROJECTORS) == {
        "mano_surface", "inspire_piezo", "fingertip_3axis", "gripper_gel_pad", "cell_grid", "none"
    }  # fmt: skip
    surface = make_tactile_projector("mano_surface", layout=layout)
    torch.testing.assert_close(surface(torch.ones(2, 778)), torch.ones(2, 351))
    assert surface.available
    default = make_tactile_projector("gripper_gel_pad", pad_shape=(4, 4))
    assert default(torch.zeros(5, 2, 4, 4)).shape == (5, 351)
    none = make_tactile_projector("none", layout=layout)
    assert isinstance(none, NoTactileSensor) and not none.available
    assert not none.coverage.any()
    with pytest.raises(RuntimeError, match=r"no tactile sensor"):
        none(torch.zeros(1))
    with pytest.raises(KeyError, match=r"unknown tactile sensor kind 'camera'"):
        make_tactile_projector("camera", layout=layout)


def test_validate_flag_skips_value_checks_only(layout):
    proj = GripperPadProjector(layout, pad_shape=(4, 4), validate=False)
    out = proj(torch.full((1, 2, 4, 4), -1e-3))  # no range check (no host sync)
    assert bool((out[0, proj.coverage] < 0).all())
    with pytest.raises(ValueError, match=r"indentation: expected shape"):
        proj(torch.zeros(1, 2, 4, 5))  # shapes are always checked


# -- the dense projection matrix -----------------------------------------------------------------
def _per_grid(proj, cells: torch.Tensor) -> torch.Tensor:
    """The projection grid by grid (each grid's weights onto its taxels): the reference."""
    out = cells.new_zeros((*cells.shape[:-1], proj.num_taxels))
    start = 0
    for k, (_, rows, cols) in enumerate(proj._grids):
        flat = cells[..., start : start + rows * cols]
        weights = getattr(proj, f"_weights_{k}").to(cells.dtype)
        out[..., getattr(proj, f"_index_{k}")] = flat @ weights.T
        start += rows * cols
    return out


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("pad_shape", [(16, 12), (4, 4), (1, 1), (3, 7)])
def test_gripper_dense_matrix_equals_the_per_grid_projection(layout, pad_shape, dtype):
    from ttp_rl.spaces.tactile import saturate

    proj = GripperPadProjector(layout, pad_shape=pad_shape, validate=False)
    h, w = pad_shape
    assert proj.dense.shape == (2 * h * w, 351)
    assert bool((proj.dense.abs().sum(0) > 0).eq(proj.coverage).all())  # covered taxels only
    field = torch.rand(5, 2, h, w, generator=torch.Generator().manual_seed(0), dtype=dtype)
    field = field * 3e-3
    cells = saturate(field, proj.depth_ref).flatten(-3)  # [5, 2 * H * W]
    want = _per_grid(proj, cells)
    tol = dict(rtol=1e-5, atol=1e-6) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(cells @ proj.dense.to(dtype), want, **tol)  # one matmul
    torch.testing.assert_close(proj(field), want, **tol)  # the numpy (CPU) path, batched
    torch.testing.assert_close(proj(field[2]), want[2], **tol)  # and unbatched
    grad = proj(field.clone().requires_grad_())  # the torch path keeps autograd
    assert grad.requires_grad and grad.dtype == dtype
    torch.testing.assert_close(grad.detach(), want, **tol)


def test_inspire_dense_matrix_equals_the_per_grid_projection(layout):
    proj = InspirePiezoProjector(layout)
    assert proj.dense.shape == (INSPIRE_NUM_CELLS, 351)
    flat = torch.rand(3, INSPIRE_NUM_CELLS, generator=torch.Generator().manual_seed(1)) * 4095
    want = _per_grid(proj, flat / proj.full_scale)
    torch.testing.assert_close(proj(flat), want)
    torch.testing.assert_close((flat / proj.full_scale) @ proj.dense, want)
    torch.testing.assert_close(proj(flat.requires_grad_()).detach(), want)


def test_dense_matrix_is_derived_not_stored(layout):
    proj = GripperPadProjector(layout, pad_shape=(4, 4))
    assert not any(k in ("dense", "_span_dense") for k in proj.state_dict())
