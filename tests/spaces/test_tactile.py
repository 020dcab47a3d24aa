"""Tests for the MANO-surface projectors and the tactile proxy (ttp_rl.spaces.tactile)."""

from __future__ import annotations

import math

import pytest
import torch

from ttp_rl.hand.standin import load_standin_hand
from ttp_rl.spaces.tactile import (
    mesh_vertex_areas,
    mesh_vertex_normals,
    patch_vertex_forces,
    patches_to_taxels,
    saturate,
    taxels_to_vertices,
    vertices_to_taxels,
)
from ttp_rl.spaces.taxels import load_taxel_layout


@pytest.fixture(scope="module")
def layout():
    return load_taxel_layout("v1", side="right")


@pytest.fixture(scope="module")
def hand():
    params = load_standin_hand("right")
    verts = params.v_template.double()
    return verts, mesh_vertex_normals(verts, params.faces), params


def _tip_vertex(layout, hand) -> int:
    """The index fingertip's anchor vertex nearest the tip pole."""
    _, _, params = hand
    return int(params.tip_vertex_ids[1])


# -- per-vertex ---------------------------------------------------------------------------------
def test_vertices_all_ones_and_zeros(layout):
    ones = vertices_to_taxels(torch.ones(3, 778), layout)
    torch.testing.assert_close(ones, torch.ones(3, 351))
    assert not vertices_to_taxels(torch.zeros(778), layout).any()


def test_single_vertex_contact_is_local_and_conserved(layout, hand):
    v = _tip_vertex(layout, hand)
    t = int(layout.vertex_to_taxel[v])
    assert t >= 0 and layout.region_names[int(layout.taxel_region[t])] == "index_tip"
    signal = torch.zeros(778)
    signal[v] = 1.0
    mean = vertices_to_taxels(signal, layout)
    assert mean.nonzero().flatten().tolist() == [t]
    size = int(layout.cell_sizes()[t])
    assert float(mean[t]) == pytest.approx(1.0 / size)
    assert float(vertices_to_taxels(signal, layout, reduce="max")[t]) == 1.0
    # mass: sum over taxels of mean * cell size = number of covered contact vertices
    signal = (torch.rand(778, generator=torch.Generator().manual_seed(0)) > 0.5).float()
    mean = vertices_to_taxels(signal, layout)
    covered = layout.vertex_to_taxel >= 0
    assert float((mean * layout.cell_sizes()).sum()) == pytest.approx(float(signal[covered].sum()))


def test_uncovered_vertex_reaches_no_taxel(layout):
    v = int((layout.vertex_to_taxel == -1).nonzero()[0])
    signal = torch.zeros(778)
    signal[v] = 1.0
    assert not vertices_to_taxels(signal, layout).any()


def test_round_trip(layout):
    x = torch.rand(2, 351)
    verts = taxels_to_vertices(x, layout)
    assert verts.shape == (2, 778)
    assert bool((verts[:, layout.vertex_to_taxel == -1] == 0).all())
    for reduce in ("mean", "max"):
        torch.testing.assert_close(vertices_to_taxels(verts, layout, reduce=reduce), x)
    nan = taxels_to_vertices(x, layout, fill=float("nan"))
    assert bool(nan[:, layout.vertex_to_taxel == -1].isnan().all())


@pytest.mark.parametrize(
    ("signal", "kwargs", "match"),
    [
        (torch.zeros(3, 777), {}, r"signal: expected shape \[\*B, 778\], got \[3, 777\]"),
        (torch.full((778,), float("nan")), {}, r"signal: non-finite value nan at index \[0\]"),
        (torch.full((778,), 1.5), {}, r"signal: values must be in \[0.0, 1.0\], got 1.5"),
        (torch.zeros(778), {"reduce": "sum"}, r"reduce must be 'mean' or 'max', got 'sum'"),
    ],
)
def test_vertices_bad_input(layout, signal, kwargs, match):
    with pytest.raises(ValueError, match=match):
        vertices_to_taxels(signal, layout, **kwargs)


# -- mesh quantities ----------------------------------------------------------------------------
def test_mesh_quantities(hand):
    verts, normals, params = hand
    areas = mesh_vertex_areas(verts, params.faces)
    cross = torch.linalg.cross(
        verts[params.faces[:, 1]] - verts[params.faces[:, 0]],
        verts[params.faces[:, 2]] - verts[params.faces[:, 0]],
    )
    assert float(areas.sum()) == pytest.approx(float(0.5 * cross.norm(dim=-1).sum()))
    torch.testing.assert_close(normals.norm(dim=-1), torch.ones(778, dtype=torch.float64))
    batched = mesh_vertex_normals(verts.expand(2, 778, 3), params.faces)
    torch.testing.assert_close(batched[1], normals)
    # outward: normals point away from the centroid on average
    assert float(((verts - verts.mean(0)) * normals).sum(-1).mean()) > 0


# -- contact patches ----------------------------------------------------------------------------
def _patch(verts, normals, v, *, force=1.0, distance=0.0, valid=True):
    return dict(
        positions=verts[v].view(1, 1, 3),
        normals=normals[v].view(1, 1, 3),
        forces=torch.tensor([[force]], dtype=verts.dtype),
        distances=torch.tensor([[distance]], dtype=verts.dtype),
        valid=torch.tensor([[valid]]),
        vertices=verts.unsqueeze(0),
        vertex_normals=normals.unsqueeze(0),
    )


def test_patch_force_conserved_and_on_contact_side(layout, hand):
    verts, normals, _ = hand
    v = _tip_vertex(layout, hand)
    p = _patch(verts, normals, v, force=2.5)
    p.pop("distances")
    vf = patch_vertex_forces(**p)
    assert vf.shape == (1, 778)
    assert float(vf.sum()) == pytest.approx(2.5)
    assert float(vf.min()) >= 0
    lit = vf[0] > 0
    assert bool((normals[lit] @ normals[v] > 0).all())  # only vertices facing the patch
    assert bool(((verts[lit] - verts[v]).norm(dim=-1) <= 3 * 0.005 + 1e-12).all())


def test_patch_on_index_tip_lights_index_tip_only(layout, hand):
    verts, normals, _ = hand
    v = _tip_vertex(layout, hand)
    tax = patches_to_taxels(**_patch(verts, normals, v), layout=layout, sigma=0.002)
    regions = {layout.region_names[int(r)] for r in layout.taxel_region[tax[0] > 0]}
    assert regions == {"index_tip"}
    # default kernel (5 mm): the index finger only, peak on the tip
    tax = patches_to_taxels(**_patch(verts, normals, v), layout=layout)
    regions = {layout.region_names[int(r)] for r in layout.taxel_region[tax[0] > 0]}
    assert regions <= {"index_tip", "index_distal"} and "index_tip" in regions
    assert layout.region_names[int(layout.taxel_region[tax[0].argmax()])] == "index_tip"


def test_patch_pressure_matches_hand_computation(layout, hand):
    verts, normals, _ = hand
    v = _tip_vertex(layout, hand)
    p = _patch(verts, normals, v, force=0.7)
    tax = patches_to_taxels(**p, layout=layout, pressure_ref=2.0e4)
    p.pop("distances")
    vf = patch_vertex_forces(**p)[0]
    cell_force = torch.zeros(351, dtype=vf.dtype)
    covered = layout.vertex_to_taxel >= 0
    cell_force.index_add_(0, layout.vertex_to_taxel[covered], vf[covered])
    want = 1 - torch.exp(-cell_force / layout.taxel_area.double() / 2.0e4)
    torch.testing.assert_close(tax[0], want)
    assert float(tax.max()) < 1


def test_zero_force_far_patch_gives_zero(layout, hand):
    verts, normals, _ = hand
    v = _tip_vertex(layout, hand)
    tax = patches_to_taxels(**_patch(verts, normals, v, force=0.0, distance=0.05), layout=layout)
    assert not tax.any()
    # a patch far from the hand in space, with force, reaches nothing either
    p = _patch(verts, normals, v, force=3.0)
    p["positions"] = p["positions"] + 1.0
    assert not patches_to_taxels(**p, layout=layout).any()
    # invalid patches are ignored
    assert not patches_to_taxels(**_patch(verts, normals, v, valid=False), layout=layout).any()


def test_near_zero_force_patch_gives_decayed_pseudo_contact(layout, hand):
    verts, normals, _ = hand
    v = _tip_vertex(layout, hand)
    t = int(layout.vertex_to_taxel[v])
    tax = patches_to_taxels(
        **_patch(verts, normals, v, force=0.0, distance=0.002), layout=layout, decay_distance=0.003
    )
    assert float(tax[0, t]) == pytest.approx(math.exp(-2.0 / 3.0))
    assert float(tax.max()) == pytest.approx(math.exp(-2.0 / 3.0))
    regions = {layout.region_names[int(r)] for r in layout.taxel_region[tax[0] > 0]}
    assert regions <= {"index_tip", "index_distal"}
    # touching (distance <= 0) is a full pseudo-contact
    tax = patches_to_taxels(**_patch(verts, normals, v, force=0.0, distance=-0.001), layout=layout)
    assert float(tax[0, t]) == pytest.approx(1.0)


def test_force_and_pseudo_combine_by_max(layout, hand):
    verts, normals, _ = hand
    v = _tip_vertex(layout, hand)
    a = _patch(verts, normals, v, force=0.05)
    b = _patch(verts, normals, v, force=0.0, distance=0.001)
    both = {k: torch.cat([a[k], b[k]], 1) if k not in ("vertices", "vertex_normals") else a[k]
            for k in a}  # fmt: skip
    ta = patches_to_taxels(**a, layout=layout)
    tb = patches_to_taxels(**b, layout=layout)
    torch.testing.assert_close(patches_to_taxels(**both, layout=layout), torch.maximum(ta, tb))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"forces": torch.tensor([[-1.0]])}, r"forces: values must be >= 0.0, got -1.0"),
        ({"positions": torch.full((1, 1, 3), float("inf"))}, r"positions: non-finite value inf"),
        ({"normals": torch.zeros(1, 1, 3)}, r"normals: a valid patch has a zero normal"),
        ({"distances": torch.zeros(1, 2)}, r"distances: expected shape \[\*B, 1\], got \[1, 2\]"),
        ({"vertices": torch.zeros(1, 700, 3)}, r"vertices: expected shape \[\*B, 778, 3\]"),
        ({"valid": torch.ones(2, 1, dtype=torch.bool)}, r"valid: batch shape \[2\] differs"),
    ],
)
def test_patches_bad_input(layout, hand, change, match):
    verts, normals, _ = hand
    p = _patch(verts.float(), normals.float(), _tip_vertex(layout, hand))
    p.update(change)
    with pytest.raises(ValueError, match=match):
        patches_to_taxels(**p, layout=layout)


def test_saturate():
    x = torch.tensor([0.0, 1.0, 1e9])
    torch.testing.assert_close(saturate(x, 1.0), torch.tensor([0.0, 1 - math.exp(-1), 1.0]))
    with pytest.raises(ValueError, match=r"reference must be > 0, got 0.0"):
        saturate(x, 0.0)
