"""The hand meshes of the viewers: posing from unified vectors, the rest display, colours."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ttp_rl.hand import make_hand_model
from ttp_rl.spaces.action import slot
from ttp_rl.spaces.taxels import load_taxel_layout
from ttp_rl.viz.heatmap import NO_DATA_COLOR, colormap_table


def test_pose_reads_the_unified_slots(hands):
    g = torch.Generator().manual_seed(0)
    u = torch.zeros(4, 200)
    u[:, slot("eef_position")] = torch.rand(4, 3, generator=g)
    u[:, slot("eef_rotation")] = torch.rand(4, 3, generator=g) - 0.5
    u[:, slot("right_theta")] = 0.3 * torch.randn(4, 45, generator=g)
    u[:, slot("right_beta")] = torch.randn(4, 10, generator=g)
    chunk = u[:, None].expand(4, 5, 200)  # [B, K, 200]: betas come from the state
    posed = hands.pose(chunk, state=u)
    verts, kp = posed["right"]
    assert verts.shape == (4, 5, 778, 3) and kp.shape == (4, 5, 21, 3)
    ref = make_hand_model("right")(
        betas=u[:, slot("right_beta")], hand_pose=u[:, slot("right_theta")],
        global_orient=u[:, slot("eef_rotation")], transl=u[:, slot("eef_position")],
    )
    torch.testing.assert_close(verts[:, 2], ref.vertices)
    with pytest.raises(ValueError, match="not a prefix"):
        hands.pose(chunk, state=torch.zeros(3, 200))


def test_rest_display_shows_both_palms_up(hands):
    rest = hands.rest()
    assert rest["left"][:, 0].max() < 0 < rest["right"][:, 0].min()
    for side in ("left", "right"):
        layout = load_taxel_layout(side=side)
        v = rest[side]
        # the volar (taxel) side faces +z: taxel anchors lie above the hand's mid-plane
        assert v[layout.taxel_vertex, 2].mean() > v[:, 2].mean()


def test_colors_mark_hands_without_sensor(hands):
    tactile = torch.ones(3, 2, 351)
    available = torch.tensor([[True, False]] * 3)
    cols = hands.colors(tactile, available=available)
    assert cols["left"].shape == (3, 778, 3) and cols["left"].dtype == np.uint8
    assert (cols["right"] == np.array(NO_DATA_COLOR, np.uint8)).all()
    covered = load_taxel_layout(side="left").vertex_to_taxel >= 0
    assert (cols["left"][:, covered.numpy()] == colormap_table("inferno")[255]).all()
    with pytest.raises(ValueError, match=r"tactile\[left\].*must be in \[0, 1\]"):
        hands.colors(torch.full((2, 351), 2.0))
    with pytest.raises(ValueError, match=r"available: expected shape \[3, 2\]"):
        hands.colors(tactile, available=torch.ones(2, dtype=torch.bool))
