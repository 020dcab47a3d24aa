"""Round trip of every feature through ttp_rl's LeRobot writer/reader, and torchrl's reader."""

from __future__ import annotations

import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from tactile_fixtures import drop_video_checksums, make_episode, write_dataset

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.reader import open_dataset
from ttp_rl.data.writer import LeRobotWriter

CAMS = {"ego": (32, 48), "left_wrist": (32, 32)}


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0**2 / max(mse, 1e-12)))


@pytest.mark.parametrize("version, frames_per_file", [("v3.0", 15), ("v3.0", 50_000), ("v2.1", 0)])
def test_round_trip_every_feature(tmp_path, version, frames_per_file):
    root = tmp_path / "ds"
    lengths = (12, 7, 20)
    eps = write_dataset(root, lengths, cameras=CAMS, mano_sides=("left", "right"), version=version,
                        frames_per_file=frames_per_file or 50_000,
                        embodiments=["human_mano", "franka_inspire", "human_mano"])
    ds = open_dataset(root)
    assert ds.version == version and ds.fps == 30 and len(ds) == 3 and ds.num_frames == sum(lengths)
    assert sorted(ds.video_keys) == sorted(lf.image_feature(c) for c in CAMS)
    offset = 0
    for i, ep in enumerate(eps):
        cols = ds.columns(i)
        for key, value in ep.items():
            if key.startswith(lf.IMAGES_PREFIX):
                frames = ds.frames(i, key).numpy()
                assert frames.shape == value.shape and frames.dtype == np.uint8
                assert _psnr(frames, value) > 33.0, key  # yuv420p halves chroma resolution
            else:
                assert cols[key].dtype == torch.from_numpy(value).dtype, key
                torch.testing.assert_close(cols[key], torch.from_numpy(value), rtol=0, atol=0)
        T = lengths[i]
        assert cols[lf.FRAME_INDEX].tolist() == list(range(T))
        assert cols[lf.EPISODE_INDEX].tolist() == [i] * T
        assert cols[lf.INDEX].tolist() == list(range(offset, offset + T))
        torch.testing.assert_close(cols[lf.TIMESTAMP], torch.arange(T, dtype=torch.float32) / 30)
        assert ds.task(i) == f"task number {i % 2}"
        assert ds.tasks[int(cols[lf.TASK_INDEX][0])] == ds.task(i)
        offset += T
    assert [ds.embodiment(i) for i in range(3)] == ["human_mano", "franka_inspire", "human_mano"]
    assert ds.info[lf.TTP_INFO_KEY]["embodiments"] == ["franka_inspire", "human_mano"]
    if version == "v3.0" and frames_per_file == 15:
        files = [e.data_file for e in ds.episodes]  # episodes 0-1 share a file, 2 starts a new one
        assert files[0] == files[1] != files[2]
    full = ds.episode(1)
    assert full["task"] == "task number 1" and full[lf.EMBODIMENT_COLUMN] == "franka_inspire"


def test_stats_json(tmp_path):
    root = tmp_path / "ds"
    eps = write_dataset(root, (9, 11))
    stats = json.loads((root / lf.STATS_PATH).read_text())
    state = np.concatenate([e[lf.STATE] for e in eps]).astype(np.float64)
    for name in ("mean", "std", "min", "max", "q01", "q99"):
        assert len(stats[lf.STATE][name]) == 200
    np.testing.assert_allclose(stats[lf.STATE]["mean"], state.mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(stats[lf.STATE]["std"], state.std(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats[lf.STATE]["q99"], np.quantile(state, 0.99, axis=0), rtol=1e-6)
    assert np.array(stats[lf.image_feature("ego")]["mean"]).shape == (3, 1, 1)
    assert lf.STATE_MASK not in stats  # bool masks have no stats


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_torchrl_lerobot_reader_opens_it(tmp_path, monkeypatch, version):
    pytest.importorskip("datasets")  # torchrl's reader loads the parquets with it
    from huggingface_hub import constants
    from torchrl.data.datasets.lerobot import LeRobotExperienceReplay

    root = tmp_path / "ds"
    eps = write_dataset(root, (6, 5), version=version)
    # a local Hugging Face cache entry pointing at the dataset, read offline
    repo = tmp_path / "hub" / "datasets--local--tactile"
    commit = "0" * 40
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    (repo / "snapshots").mkdir()
    os.symlink(root, repo / "snapshots" / commit)
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    rb = LeRobotExperienceReplay("local/tactile", root=tmp_path / "trl", download=True,
                                 batch_size=4, decode_video=False)
    data = rb._storage._storage
    assert data.batch_size == torch.Size([11])
    state = torch.from_numpy(np.concatenate([e[lf.STATE] for e in eps]))
    torch.testing.assert_close(data["observation", "state"], state)
    left = torch.from_numpy(np.concatenate([e[lf.TACTILE_LEFT] for e in eps]))
    torch.testing.assert_close(data["observation", "tactile", "left"], left)
    assert data["episode"].tolist() == [0] * 6 + [1] * 5
    assert list(data["language_instruction"]) == ["task number 0"] * 6 + ["task number 1"] * 5
    ref = data["observation", "image", "ego"]
    if version == "v3.0":  # one file, episodes back to back
        assert ref.frame_index.tolist() == list(range(11)) and ref.file_id.tolist() == [0] * 11
    else:  # one file per episode
        assert ref.frame_index.tolist() == list(range(6)) + list(range(5))
        assert ref.file_id.tolist() == [0] * 6 + [1] * 5
    assert rb.sample()["observation", "state"].shape == (4, 200)


def test_unfinalized_write_is_unreadable(tmp_path):
    root = tmp_path / "ds"
    w = LeRobotWriter(root, fps=10, features=lf.tactile_features(cameras={}), embodiment="human_mano")
    w.add_episode(make_episode(5, seed=0, cameras={}), task="t")
    # killed here: no finalize
    with pytest.raises(FileNotFoundError, match="info.json"):
        open_dataset(root)
    w.finalize()
    assert len(open_dataset(root)) == 1
    assert not [p for p in root.rglob("*") if ".tmp-" in p.name]


def test_writer_refuses_a_non_empty_folder(tmp_path):
    write_dataset(tmp_path / "ds", (3,), cameras={})
    with pytest.raises(FileExistsError, match="overwrite"):
        LeRobotWriter(tmp_path / "ds", fps=10, embodiment="human_mano")


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda f: f[lf.TACTILE_LEFT].__setitem__((3, 7), np.nan), r"episode 0 frame 3 key observation.tactile.left: non-finite"),
        (lambda f: f[lf.TACTILE_RIGHT].__setitem__((2, 0), 1.5), r"episode 0 frame 2 key observation.tactile.right: values outside \[0, 1\]"),
        (lambda f: f.__setitem__(lf.STATE, np.zeros((6, 199), np.float32)), r"key observation.state: wrong shape: expected \[T, 200\], got \[6, 199\]"),
        (lambda f: f.__setitem__(lf.ACTION, np.zeros((5, 200), np.float32)), r"share one length"),
        (lambda f: f.pop(lf.ACTION_MASK), r"missing feature\(s\) \['action_mask'\]"),
        (lambda f: f.__setitem__("observation.bogus", np.zeros((6, 1))), r"unknown feature\(s\) \['observation.bogus'\]"),
        (lambda f: f.__setitem__(lf.image_feature("ego"), np.zeros((6, 32, 32, 3), np.float32)), r"key observation.images.ego: expected uint8"),
    ],
)
def test_writer_rejects_bad_episodes(tmp_path, edit, match):
    w = LeRobotWriter(tmp_path / "ds", fps=10, features=lf.tactile_features(cameras={"ego": (32, 32)}),
                      embodiment="human_mano")
    frames = make_episode(6, seed=0)
    edit(frames)
    with pytest.raises(ValueError, match=match):
        w.add_episode(frames, task="t")


def test_unknown_embodiment_names_the_known_ones(tmp_path):
    w = LeRobotWriter(tmp_path / "ds", fps=10, features=lf.tactile_features(cameras={}), embodiment="human_mano")
    with pytest.raises(ValueError, match=r"episode 0: unknown embodiment 'octopus'.*franka_inspire"):
        w.add_episode(make_episode(4, seed=0, cameras={}), task="t", embodiment="octopus")
    with pytest.raises(ValueError, match="unknown embodiment"):
        LeRobotWriter(tmp_path / "ds2", fps=10, embodiment="octopus")


def test_reader_names_file_episode_and_key_of_bad_data(tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, (8, 6))
    ds = open_dataset(root)
    # NaN written by hand into the parquet (the writer refuses it)
    path = ds.episodes[1].data_file
    table = pq.read_table(path)
    left = np.stack(table.column(lf.TACTILE_LEFT).to_pylist()).astype(np.float32)
    left[8 + 4, 10] = np.nan  # episode 1, frame 4
    import pyarrow as pa
    col = pa.FixedSizeListArray.from_arrays(pa.array(left.reshape(-1)), 351)
    pq.write_table(table.set_column(table.schema.get_field_index(lf.TACTILE_LEFT), lf.TACTILE_LEFT, col), path)
    ds = open_dataset(root)
    ds.columns(0)  # episode 0 is intact
    with pytest.raises(ValueError, match=rf"{path}: episode 1 frame 4 key observation.tactile.left: non-finite"):
        ds.columns(1)
    # truncated parquet
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=rf"{path}: episode 0: unreadable parquet"):
        open_dataset(root).columns(0)


def test_reader_names_missing_and_short_videos(tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, (8, 6))
    ds = open_dataset(root)
    video, _ = ds.episodes[1].videos[lf.image_feature("ego")]
    # rewrite the file with 10 of its 14 frames: episode 1 (frames 8..13) is short
    from ttp_rl.data.video import VideoFileWriter, decode_frames
    frames = decode_frames(video, fps=30)
    with VideoFileWriter(video, fps=30, height=32, width=32) as vw:
        vw.write(frames[:10])
    # the re-encoded file no longer has the sha256 the writer recorded: even episode 0 is refused
    with pytest.raises(ValueError, match=r"episode 0 key observation.images.ego: sha256 .*, expected .*"
                       r"the file changed after it was written"):
        open_dataset(root).frames(0, lf.image_feature("ego"))
    drop_video_checksums(root)  # as a dataset written elsewhere: the frames alone are judged
    ds = open_dataset(root)
    ds.frames(0, lf.image_feature("ego"))
    with pytest.raises(ValueError, match=r"episode 1 key observation.images.ego: .*short video"):
        ds.frames(1, lf.image_feature("ego"))
    video.unlink()
    with pytest.raises(ValueError, match=r"episode 0 key observation.images.ego: .*missing"):
        ds.frames(0, lf.image_feature("ego"))


def test_feature_stats_subsample_keeps_exact_moments():
    from ttp_rl.data.feature_stats import FeatureStats

    rng = np.random.default_rng(0)
    x = rng.standard_normal((5000, 3))
    s = FeatureStats(max_rows=2000)
    for part in np.array_split(x, 17):
        s.update(part)
    d = s.as_dict()
    np.testing.assert_allclose(d["mean"], x.mean(0), atol=1e-12)
    np.testing.assert_allclose(d["std"], x.std(0), atol=1e-9)
    np.testing.assert_allclose(d["min"], x.min(0))
    assert d["count"] == [5000] and s.stride == 4  # 5000 rows > 2000: every 4th row is kept
    np.testing.assert_allclose(d["q99"], np.quantile(x[::4], 0.99, axis=0))
    np.testing.assert_allclose(d["q01"], np.quantile(x, 0.01, axis=0), atol=0.2)


def test_v21_without_embodiment_column_falls_back_to_info(tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, (4, 3), cameras={}, version="v2.1")
    path = root / lf.V21_EPISODES_PATH
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    path.write_text("".join(json.dumps({k: v for k, v in r.items() if k != lf.EMBODIMENT_COLUMN}) + "\n" for r in rows))
    ds = open_dataset(root)
    assert ds.embodiment(1) == "human_mano"  # info.json's ttp_rl entry names one embodiment
    assert ds.tasks == {0: "task number 0", 1: "task number 1"}


def test_video_changed_after_writing_is_refused_by_its_sha256(tmp_path):
    """mp4 has no checksums (flipped bits can decode to plausible wrong frames): the writer records
    each video's sha256 in info.json, the reader and ``check --decode`` compare it."""
    from ttp_rl.data.check import check_dataset

    root = tmp_path / "ds"
    write_dataset(root, (4, 3))
    video, _ = open_dataset(root).episodes[1].videos[lf.image_feature("ego")]
    info = json.loads((root / lf.INFO_PATH).read_text())
    rel = video.relative_to(root).as_posix()
    assert info[lf.TTP_INFO_KEY][lf.VIDEO_SHA256_KEY] == {rel: lf.file_sha256(video)}
    with open(video, "ab") as f:  # trailing bytes: every frame still decodes as written
        f.write(b"\0" * 64)
    with pytest.raises(ValueError, match=rf"{video}: episode 1 key observation.images.ego: sha256 "
                       r"[0-9a-f]{16}\.\.\., expected [0-9a-f]{16}\.\.\. as info.json's 'ttp_rl' entry"):
        open_dataset(root).frames(1, lf.image_feature("ego"))
    assert check_dataset(root) == []  # the fast check does not read the bytes
    (p,) = check_dataset(root, decode=True)
    assert p.file == str(video) and p.key == lf.image_feature("ego") and "sha256" in p.message
    drop_video_checksums(root)
    assert open_dataset(root).frames(1, lf.image_feature("ego")).shape == (3, 32, 32, 3)
