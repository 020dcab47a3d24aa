"""The dataset check command: a clean dataset passes; each corrupt input is named precisely."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from tactile_fixtures import rewrite_column, set_episode_field, write_dataset

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.check import check_dataset, main
from ttp_rl.data.reader import open_dataset
from ttp_rl.data.video import VideoFileWriter, decode_frames


@pytest.fixture
def root(tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, (6, 5, 4), cameras={"ego": (32, 32)}, mano_sides=("right",))
    return root


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_clean_dataset_passes(tmp_path, version):
    root = tmp_path / "ds"
    write_dataset(root, (6, 5), cameras={"ego": (32, 32)}, version=version)
    assert check_dataset(root, decode=True) == []
    assert main([str(root)]) == 0


def test_command_line_exit_codes(root, capsys):
    assert main([str(root)]) == 0 and capsys.readouterr().out == ""
    path = open_dataset(root).episodes[0].data_file
    rewrite_column(path, lf.TACTILE_LEFT, lambda a: np.where(np.arange(a.size).reshape(a.shape) == 351 * 3 + 4, np.nan, a))
    bad = subprocess.run([sys.executable, "-m", "ttp_rl.data.check", str(root)], capture_output=True, text=True)
    assert bad.returncode == 1
    assert bad.stdout.splitlines() == [
        f"{path}: episode 0 frame 3 key observation.tactile.left: non-finite values (NaN or inf) in 1 frame(s)"]


def _one(problems, **want):
    assert len(problems) == 1, [str(p) for p in problems]
    p = problems[0]
    for k, v in want.items():
        got = getattr(p, k)
        assert (v in got) if k == "message" else (got == v), (k, str(p))
    return p


def test_nan_and_range(root):
    path = open_dataset(root).episodes[1].data_file
    def edit(a):
        a[6 + 3, 10] = 1.25  # episode 1 frame 3
        a[6 + 4, 11] = -0.5
        return a
    rewrite_column(path, lf.TACTILE_RIGHT, edit)
    p = _one(check_dataset(root), file=str(path), episode=1, frame=3, key=lf.TACTILE_RIGHT,
             message="values outside [0, 1] in 2 frame(s) (frames 3, 4), e.g. 1.25")
    assert str(p).startswith(f"{path}: episode 1 frame 3 key observation.tactile.right: values outside")


def test_wrong_shape(root):
    path = open_dataset(root).episodes[0].data_file
    rewrite_column(path, lf.mano_feature("right", "betas"), lambda a: a[:, :9])
    problems = check_dataset(root)
    assert {p.episode for p in problems} == {0, 1, 2}
    assert all(p.key == "observation.mano.right.betas" and "expected [T, 10], got [" in p.message for p in problems)


def test_truncated_parquet(root):
    path = open_dataset(root).episodes[0].data_file
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 200])
    _one(check_dataset(root), file=str(path), episode=0, message="unreadable parquet")


def test_unknown_embodiment(root):
    set_episode_field(root, 2, lf.EMBODIMENT_COLUMN, "octopus")
    _one(check_dataset(root), episode=2, key=lf.EMBODIMENT_COLUMN,
         message="unknown embodiment 'octopus'; known embodiments: human_mano, franka_inspire")


def test_short_and_missing_video(root):
    video, _ = open_dataset(root).episodes[0].videos[lf.image_feature("ego")]
    frames = decode_frames(video, fps=30)
    with VideoFileWriter(video, fps=30, height=32, width=32) as vw:
        vw.write(frames[:12])  # episode 2 needs frames 11..14
    _one(check_dataset(root), file=str(video), episode=2, frame=1, key=lf.image_feature("ego"),
         message="short video: the episode needs frames 11..14 of the file, it has 12")
    video.unlink()
    _one(check_dataset(root), file=str(video), episode=0, key=lf.image_feature("ego"), message="video file is missing")


def test_wrong_lengths_and_bookkeeping(root):
    ds = open_dataset(root)
    path = ds.episodes[0].data_file
    import pyarrow as pa
    import pyarrow.parquet as pq
    table = pq.read_table(path)
    fi = table.column(lf.FRAME_INDEX).to_numpy().copy()
    fi[2] = 7
    table = table.set_column(table.schema.get_field_index(lf.FRAME_INDEX), lf.FRAME_INDEX, pa.array(fi))
    pq.write_table(table, path)
    _one(check_dataset(root), episode=0, frame=2, key=lf.FRAME_INDEX, message="expected 2, got 7")
    set_episode_field(root, 1, "length", 9)
    msgs = [str(p) for p in check_dataset(root)]
    assert any("episode 1 key action: wrong length: metadata says 9 frames, column has 5" in m for m in msgs)
    assert any("total_frames is 15, the metadata holds 19" in m for m in msgs)


def test_schema_and_missing_metadata(root):
    info_path = root / lf.INFO_PATH
    info = json.loads(info_path.read_text())
    info["features"][lf.TACTILE_LEFT]["shape"] = [350]
    info_path.write_text(json.dumps(info))
    msgs = [str(p) for p in check_dataset(root)]
    assert f"{info_path}: key observation.tactile.left: wrong feature spec: expected float32 [351], got float32 [350]" in msgs
    info_path.unlink()
    (p,) = check_dataset(root)
    assert p.file == str(info_path) and "missing" in p.message
