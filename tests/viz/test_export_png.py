"""Headless PNG export of the tactile heatmap on the two hands."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ttp_rl.viz.export import render_tactile_png


def _read(path):
    from matplotlib.image import imread

    return imread(path)[..., :3]  # [H, W, 3] floats


def test_png_shows_the_touch(tmp_path, hands):
    dark = _read(render_tactile_png(tmp_path / "zero.png", torch.zeros(2, 351), hands=hands, dpi=60))
    assert dark.shape == (round(4.2 * 60), 8 * 60, 3)
    touch = torch.zeros(2, 351)
    touch[1] = 1.0  # the whole right hand pressed, the left idle
    lit = _read(render_tactile_png(tmp_path / "one.png", touch, hands=hands, dpi=60, title="right"))
    w = lit.shape[1]
    right = slice(w // 2, int(w * 0.86))  # right-hand half (the colour bar is further right)
    left = slice(0, w // 2)
    assert lit[:, right].mean() > dark[:, right].mean() + 0.05
    np.testing.assert_allclose(lit[:, left].mean(), dark[:, left].mean(), atol=0.01)
    # a hand without a sensor is grey: neither black (no contact) nor bright
    grey = _read(render_tactile_png(tmp_path / "grey.png", touch, available=[True, False],
                                    hands=hands, dpi=60))
    assert abs(grey[:, right].mean() - lit[:, right].mean()) > 0.02


def test_png_rejects_bad_tactile(tmp_path, hands):
    with pytest.raises(ValueError, match=r"expected \[2, 351\]"):
        render_tactile_png(tmp_path / "x.png", torch.zeros(351), hands=hands)
    with pytest.raises(ValueError, match=r"must be in \[0, 1\]"):
        render_tactile_png(tmp_path / "x.png", torch.full((2, 351), 4.0), hands=hands)
    render_tactile_png(tmp_path / "x.png", torch.full((2, 351), 4.0), hands=hands, vmin=0.0, vmax=4.0)


def test_dataset_frame_cli(synthetic_dataset, tmp_path):
    from ttp_rl.data import lerobot_format as lf
    from ttp_rl.data.reader import open_dataset
    from ttp_rl.viz.export import main, render_dataset_frame

    out = tmp_path / "frame.png"
    assert main([str(synthetic_dataset), "--episode", "1", "--out", str(out), "--dpi", "50"]) == 0
    assert _read(out).shape == (210, 400, 3)
    # the default frame is the one with the most touch
    right = open_dataset(synthetic_dataset).numpy_columns(1, [lf.TACTILE_RIGHT])[lf.TACTILE_RIGHT]
    _, frame = render_dataset_frame(tmp_path / "f.png", synthetic_dataset, 1, dpi=50)
    assert frame == int(right.sum(-1).argmax())
    with pytest.raises(IndexError, match="frame 999 out of range"):
        render_dataset_frame(tmp_path / "g.png", synthetic_dataset, 1, frame=999)


def test_package_exports_load_lazily():
    import ttp_rl.viz as viz

    assert callable(viz.log_rollout) and callable(viz.render_tactile_png)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        viz.nope  # noqa: B018
