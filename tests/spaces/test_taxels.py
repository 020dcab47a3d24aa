"""Tests for the taxel layout (ttp_rl.spaces.taxels, ttp_rl.spaces.taxel_build)."""

from __future__ import annotations

import dataclasses
import json
import shutil

import pytest
import torch

from ttp_rl.hand.standin import load_standin_hand
from ttp_rl.keys import NUM_TAXELS
from ttp_rl.spaces.taxel_build import (
    build_shipped_layouts,
    build_taxel_layout,
    canonical_uv,
    layout_for_hand,
)
from ttp_rl.spaces.taxels import (
    REGION_BUDGET,
    REGION_NAMES,
    TENSOR_FIELDS,
    TaxelLayout,
    group_uv,
    layout_asset_paths,
    load_taxel_layout,
)


@pytest.fixture(scope="module")
def right() -> TaxelLayout:
    return load_taxel_layout("v1", side="right")


@pytest.fixture(scope="module")
def left() -> TaxelLayout:
    return load_taxel_layout("v1", side="left")


def test_shape_and_budget(right):
    assert right.num_taxels == NUM_TAXELS == 351
    assert right.num_vertices == 778
    assert right.region_names == REGION_NAMES
    assert sum(REGION_BUDGET.values()) == 351
    for r, name in enumerate(REGION_NAMES):
        assert int((right.taxel_region == r).sum()) == REGION_BUDGET[name], name
    # region order: taxels grouped by region, in REGION_NAMES order
    assert bool((right.taxel_region[1:] >= right.taxel_region[:-1]).all())


def test_fingertips_are_densest(right):
    # taxels per unit area: every tip region denser than every palm region
    density = {
        name: float(REGION_BUDGET[name] / right.taxel_area[right.region_taxels(name)].sum())
        for name in REGION_NAMES
    }
    tips = [density[f"{f}_tip"] for f in ("thumb", "index", "middle", "ring", "little")]
    palms = [density[n] for n in ("palm_thenar", "palm_hypothenar", "palm_distal")]
    assert min(tips) > max(palms)


def test_cells_are_nonempty_and_anchored(right):
    sizes = right.cell_sizes()
    assert sizes.shape == (351,)
    assert int(sizes.min()) >= 1
    assert torch.equal(right.vertex_to_taxel[right.taxel_vertex], torch.arange(351))
    assert len(set(right.taxel_vertex.tolist())) == 351
    assert bool((right.taxel_area > 0).all())
    torch.testing.assert_close(right.rest_normal.norm(dim=-1), torch.ones(351))
    assert bool(((right.taxel_uv >= 0) & (right.taxel_uv <= 1)).all())
    # some vertices stay uncovered (back of the hand, wrist)
    assert int((right.vertex_to_taxel == -1).sum()) > 0


def test_canonical_uv_is_hand_independent(right):
    for r, name in enumerate(REGION_NAMES):
        uv = right.taxel_uv[right.taxel_region == r]
        want = torch.as_tensor(canonical_uv(REGION_BUDGET[name]), dtype=torch.float32)
        torch.testing.assert_close(uv, want, rtol=0, atol=0)
        # ordered by u
        assert bool((uv[1:, 0] > uv[:-1, 0]).all())


def test_regions_are_anatomical(right):
    params = load_standin_hand("right")
    tips = params.v_template[params.tip_vertex_ids]  # [5, 3] thumb, index, middle, ring, little
    for k, finger in enumerate(("thumb", "index", "middle", "ring", "little")):
        pos = right.rest_position[right.region_taxels(f"{finger}_tip")]  # [n, 3]
        nearest = torch.cdist(pos, tips).argmin(-1)
        assert bool((nearest == k).all()), finger
    # palm taxels face the palmar side (+y on the right stand-in), fingers' mostly too
    palm = right.region_mask(("palm_thenar", "palm_hypothenar", "palm_distal"))
    assert bool((right.rest_normal[palm, 1] > 0).all())
    fingers = right.region_mask([f"{f}_{s}" for f in ("index", "middle", "ring", "little")
                                 for s in ("proximal", "middle")])  # fmt: skip
    assert float(right.rest_normal[fingers, 1].mean()) > 0.3
    # thenar on the thumb side (+z), hypothenar on the little-finger side
    thenar = right.rest_position[right.region_taxels("palm_thenar")]
    hypothenar = right.rest_position[right.region_taxels("palm_hypothenar")]
    assert float(thenar[:, 2].mean()) > float(hypothenar[:, 2].mean())


def test_build_is_deterministic_and_regenerates_shipped(right, left):
    layouts, meta = build_shipped_layouts()
    assert layouts["right"].equals(right)
    assert layouts["left"].equals(left)
    assert meta["source_hand"].startswith("standin")
    again = build_taxel_layout(load_standin_hand("right"))
    assert again.equals(layouts["right"])


def test_left_is_mirror_of_right(right, left):
    assert left.side == "left" and right.side == "right"
    for name in ("taxel_region", "vertex_to_taxel", "taxel_vertex", "taxel_uv"):
        assert torch.equal(getattr(left, name), getattr(right, name)), name
    # building directly on the left stand-in gives the same taxels
    direct = build_taxel_layout(load_standin_hand("left"))
    assert direct.equals(left)
    # the stand-in left hand is the right one mirrored in one axis
    flip = (left.rest_position + right.rest_position).abs().amax(0) < 1e-6  # [3]
    assert int(flip.sum()) == 1
    torch.testing.assert_close(left.taxel_area, right.taxel_area)


def test_group_uv_spans_regions(right):
    index, uv = group_uv(right, ("index_proximal", "index_middle"))
    assert index.numel() == REGION_BUDGET["index_proximal"] + REGION_BUDGET["index_middle"]
    assert float(uv[:, 0].min()) < 0.1 and float(uv[:, 0].max()) > 0.9
    prox = right.region_mask("index_proximal")[index]
    # proximal segment in the lower half of the joint square, middle in the upper
    assert bool((uv[prox, 0] <= 0.5).all()) and bool((uv[~prox, 0] >= 0.5).all())
    with pytest.raises(ValueError, match=r"span several groups"):
        group_uv(right, ("index_tip", "thumb_tip"))
    with pytest.raises(KeyError, match=r"unknown regions \['nose'\]"):
        group_uv(right, ("nose",))


def test_load_errors(tmp_path):
    st, js = layout_asset_paths("v1")
    with pytest.raises(FileNotFoundError, match=r"taxel_layout_v2\.safetensors"):
        load_taxel_layout("v2")
    with pytest.raises(ValueError, match=r"side must be one of"):
        load_taxel_layout("v1", side="middle")
    shutil.copy(st, tmp_path / st.name)
    info = json.loads(js.read_text())
    info["safetensors_sha256"] = "0" * 64
    (tmp_path / js.name).write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"sha256 .* does not match"):
        load_taxel_layout("v1", directory=tmp_path)
    info["format"] = "something"
    (tmp_path / js.name).write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"expected format 'ttp_rl.taxel_layout'"):
        load_taxel_layout("v1", directory=tmp_path)


def test_layout_validation(right):
    fields = {k: getattr(right, k).clone() for k in TENSOR_FIELDS}
    base = {
        "version": "v1",
        "side": "right",
        "hand_name": right.hand_name,
        "region_names": right.region_names,
    }
    with pytest.raises(ValueError, match=r"side must be one of"):
        TaxelLayout(**{**base, "side": "up"}, **fields)
    with pytest.raises(ValueError, match=r"taxel_uv: expected shape \[351, 2\]"):
        TaxelLayout(**base, **{**fields, "taxel_uv": torch.zeros(351, 3)})
    bad = fields["vertex_to_taxel"].clone()
    bad[right.taxel_vertex[0]] = 5
    with pytest.raises(ValueError, match=r"anchor lies outside its own cell"):
        TaxelLayout(**base, **{**fields, "vertex_to_taxel": bad})
    with pytest.raises(KeyError, match=r"unknown taxel region 'nose'"):
        right.region_taxels("nose")


def test_build_rejects_too_small_region():
    params = load_standin_hand("right")
    budget = {**REGION_BUDGET, "index_tip": 500}
    with pytest.raises(
        ValueError, match=r"region 'index_tip' has \d+ covered vertices, fewer than"
    ):
        build_taxel_layout(params, budget=budget)
    with pytest.raises(ValueError, match=r"budget must give >= 1 taxel"):
        build_taxel_layout(params, budget={"palm_distal": 3})


def test_any_hand_gives_same_taxel_meaning(right):
    # another MANO-interface hand: the stand-in reshaped by its shape blend shapes
    params = load_standin_hand("right")
    betas = torch.tensor([1.5, -1.0, 0.8, 0.0, 0.5, -0.5, 0.3, 0.0, 0.0, 0.2])
    other = dataclasses.replace(
        params, v_template=params.v_template + params.shapedirs @ betas, name="reshaped"
    )
    assert layout_for_hand(params).equals(right)  # the shipped one for the stand-in
    layout = layout_for_hand(other)
    assert layout.hand_name == "reshaped"
    assert torch.equal(layout.taxel_region, right.taxel_region)
    assert torch.equal(layout.taxel_uv, right.taxel_uv)
    assert int(layout.cell_sizes().min()) >= 1
    assert not torch.allclose(layout.rest_position, right.rest_position)
