"""SurfaceMarks: marks come off only when pressed within the band, for the dwell, fast enough."""

import math

import numpy as np
import pytest

from ttp_rl.envs.surface_marks import SurfaceMarks, cylinder_grid, strip_points


def _marks(**kw):
    pts = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.10, 0.0, 0.0]])
    return SurfaceMarks(pts, radius=0.01, force_band=(2.0, 8.0), **kw)


def test_removed_in_band_not_below_or_above():
    m = _marks()
    at = np.array([[0.0, 0.004, 0.0]])
    assert m.update(at, force=1.99, step=0).tolist() == []  # below the band
    assert m.update(at, force=8.01, step=1).tolist() == []  # above: a violation
    assert m.violations == 1 and m.events[-1]["kind"] == "violation"
    assert m.update(at, force=2.0, step=2).tolist() == [0]  # at the band's edge
    assert m.removed.tolist() == [True, False, False]
    assert m.update(at, force=30.0, step=3).tolist() == []  # a removed mark is not touched
    assert m.violations == 1
    far = np.array([[0.05, 0.0101, 0.0]])  # just outside the radius
    assert m.update(far, force=5.0).tolist() == []
    assert m.share_removed == pytest.approx(1 / 3)


def test_dwell_must_be_consecutive_and_speed_must_suffice():
    m = _marks(dwell_steps=3, min_speed=0.02)
    at = np.array([[0.05, 0.0, 0.0]])
    for step in range(2):
        assert m.update(at, force=5.0, speed=0.03, step=step).tolist() == []
    m.update(np.zeros((0, 3)), force=0.0)  # lifted: the dwell restarts
    assert m.dwell.tolist() == [0, 0, 0]
    for step in range(2):
        m.update(at, force=5.0, speed=0.03, step=step)
    assert m.update(at, force=5.0, speed=0.01).tolist() == []  # too slow: restarts
    for _ in range(2):
        m.update(at, force=5.0, speed=0.03)
    assert m.update(at, force=5.0, speed=0.03).tolist() == [1]
    assert [e["kind"] for e in m.events] == ["removed"]
    m.reset()
    assert not m.removed.any() and m.events == [] and m.violations == 0


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="force_band"):
        SurfaceMarks(np.zeros((1, 3)), radius=0.01, force_band=(5.0, 1.0))
    with pytest.raises(ValueError, match=r"\[M, 3\]"):
        SurfaceMarks(np.zeros((3,)), radius=0.01, force_band=(1.0, 2.0))
    with pytest.raises(ValueError, match="NaN at step 7"):
        _marks().update(np.zeros((1, 3)), force=math.nan, step=7)


def test_grids():
    g = cylinder_grid(0.02, 0.1, 8, 5)
    assert g.shape == (40, 3)
    np.testing.assert_allclose(np.hypot(g[:, 0], g[:, 1]), 0.02)
    assert g[:, 2].min() == pytest.approx(-0.04) and g[:, 2].max() == pytest.approx(0.04)
    half = cylinder_grid(0.02, 0.1, 3, 1, theta_range=(0.0, math.pi))
    np.testing.assert_allclose(half[:, 1], [0.0, 0.02, 0.0], atol=1e-12)
    s = strip_points([0, 0, 0], [0.1, 0, 0], 11)
    np.testing.assert_allclose(np.diff(s[:, 0]), 0.01)
