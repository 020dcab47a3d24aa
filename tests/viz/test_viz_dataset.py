"""``python -m ttp_rl.viz.dataset DIR --episode N --out FILE.rrd`` on the synthetic dataset."""

from __future__ import annotations

import numpy as np
import pytest

from ttp_rl.data.reader import open_dataset
from ttp_rl.viz.dataset import log_dataset_episode, main


def test_cli_writes_a_verified_episode(synthetic_dataset, tmp_path, rrd):
    out = tmp_path / "ep1.rrd"
    assert main([str(synthetic_dataset), "--episode", "1", "--out", str(out), "--max-frames", "25"]) == 0
    rrd.verify(out)
    length = min(25, open_dataset(synthetic_dataset).episodes[1].length)
    steps = rrd.steps(out)
    every = set(range(length))
    for entity in ("/camera/ego", "/hands/measured/right", "/action/target/right_theta",
                   "/trajectory/target/right", "/metrics/frame"):
        assert steps[entity] == every, entity
    # the synthetic data has no left hand (state_mask False): no mesh, slots or trajectory
    for entity in ("/hands/measured/left", "/action/target/left_theta", "/trajectory/target/left"):
        assert entity not in steps
    assert steps["/instruction"] == {0}


def test_episode_into_an_open_logger_and_errors(synthetic_dataset, tmp_path, hands, rrd):
    from ttp_rl.viz.rerun_log import RerunLogger

    ds = open_dataset(synthetic_dataset)
    path = tmp_path / "both.rrd"
    with RerunLogger(path=path, hands=hands) as logger:
        log_dataset_episode(logger, ds, 0, max_frames=5, chunk=0)
        log_dataset_episode(logger, ds, 1, max_frames=5, first_step=100)
    steps = rrd.steps(path)
    assert steps["/hands/measured/right"] == set(range(5)) | set(range(100, 105))
    assert steps["/trajectory/target/right"] == set(range(100, 105))  # chunk=0 for episode 0
    # the measured right-hand mesh sits where the dataset's MANO translation puts it
    transl = ds.numpy_columns(0, ["observation.mano.right.transl"])["observation.mano.right.transl"]
    pos = np.array(rrd.component(path, "/hands/measured/right", "Mesh3D:vertex_positions")[0])
    assert np.linalg.norm(pos.mean(0) - transl[0]) < 0.15
    with pytest.raises(IndexError, match="episode 7 out of range"):
        log_dataset_episode(tmp_path / "x.rrd", ds, 7)
