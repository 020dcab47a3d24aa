"""Colour map and taxel -> vertex interpolation: colours follow the tactile values."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ttp_rl.hand import load_standin_hand
from ttp_rl.spaces.taxels import load_taxel_layout
from ttp_rl.viz.heatmap import (
    NO_DATA_COLOR,
    TaxelInterpolator,
    colormap_table,
    tactile_colors,
)


def test_colormap_table_is_matplotlib_inferno():
    from matplotlib import colormaps

    table = colormap_table("inferno")
    assert table.shape == (256, 3) and table.dtype == np.uint8
    ref = np.round(colormaps["inferno"](np.array([0.0, 1.0]))[:, :3] * 255)
    np.testing.assert_array_equal(table[[0, 255]], ref)
    # perceptual map: luminance increases monotonically
    lum = table.astype(float) @ np.array([0.2126, 0.7152, 0.0722])
    assert (np.diff(lum) >= -0.5).all()
    with pytest.raises(ValueError, match="unknown colour map 'jet'"):
        colormap_table("jet")


def test_tactile_colors_range_nan_and_normalisation():
    table = colormap_table("inferno")
    cols = tactile_colors(torch.tensor([0.0, 0.5, 1.0, float("nan")]))
    np.testing.assert_array_equal(cols[0], table[0])
    np.testing.assert_array_equal(cols[1], table[128])
    np.testing.assert_array_equal(cols[2], table[255])
    np.testing.assert_array_equal(cols[3], NO_DATA_COLOR)
    with pytest.raises(ValueError, match=r"must be in \[0, 1\].*1\.5.*index \[1\]"):
        tactile_colors(np.array([0.2, 1.5]))
    with pytest.raises(ValueError, match="-0.1"):
        tactile_colors(np.array([-0.1]))
    with pytest.raises(ValueError, match="inf"):
        tactile_colors(np.array([np.inf]))
    # explicit normalisation maps [vmin, vmax] onto the table, and still refuses values beyond it
    np.testing.assert_array_equal(tactile_colors(np.array([10.0, 30.0]), vmin=10, vmax=30), table[[0, 255]])
    with pytest.raises(ValueError, match="after normalising"):
        tactile_colors(np.array([31.0]), vmin=10, vmax=30)
    with pytest.raises(ValueError, match="both vmin and vmax"):
        tactile_colors(np.array([0.0]), vmin=0.0)


@pytest.mark.parametrize("side", ["left", "right"])
def test_single_active_taxel_colours_its_cell(side):
    layout = load_taxel_layout(side=side)
    rest = load_standin_hand(side).v_template
    interp = TaxelInterpolator.from_layout(layout, rest_vertices=rest)
    table = colormap_table("inferno")
    for taxel in (0, 100, 200, 350):
        x = torch.zeros(351)
        x[taxel] = 1.0
        values = interp(x)  # [778]
        cols = tactile_colors(values)
        cell = layout.vertex_to_taxel == taxel
        hot = (cols == table[255]).all(-1)
        # exactly the taxel's own cell is at full value
        np.testing.assert_array_equal(hot, cell.numpy())
        covered = layout.vertex_to_taxel >= 0
        assert (values[covered & ~cell] == 0).all()
        # uncovered neighbours fade between 0 and 1; vertices far from every taxel have no data
        uncovered = values[~covered]
        finite = uncovered[~torch.isnan(uncovered)]
        assert ((finite >= 0) & (finite < 1)).all()
        assert torch.isnan(uncovered).any()


def test_interpolation_preserves_constants_and_checks_shapes():
    layout = load_taxel_layout(side="right")
    interp = TaxelInterpolator.from_layout(layout, rest_vertices=load_standin_hand("right").v_template)
    out = interp(torch.full((3, 351), 0.25))  # [3, 778]
    assert out.shape == (3, 778)
    reached = ~torch.isnan(out)
    assert reached.any(-1).all()
    torch.testing.assert_close(out[reached], torch.full_like(out[reached], 0.25))
    with pytest.raises(ValueError, match=r"\[\*B, 351\]"):
        interp(torch.zeros(2, 350))
    with pytest.raises(ValueError, match=r"rest_vertices: expected shape \[778, 3\]"):
        TaxelInterpolator.from_layout(layout, rest_vertices=torch.zeros(700, 3))
    # radius 0: only covered vertices are reached
    tight = TaxelInterpolator.from_layout(layout, rest_vertices=load_standin_hand("right").v_template, radius=0.0)
    torch.testing.assert_close(tight.reach, layout.vertex_to_taxel >= 0)
