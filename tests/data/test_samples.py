"""TactileChunkDataset: windows at episode starts and ends, splits, the cache, corrupt inputs."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from tactile_fixtures import drop_video_checksums, rewrite_column, set_episode_field, write_dataset

from ttp_rl import keys
from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.cache import resize_frames
from ttp_rl.data.reader import open_dataset
from ttp_rl.data.samples import TactileChunkDataset, make_dataloader, split_episodes
from ttp_rl.spaces.embodiments import embodiment_id

LENGTHS = (12, 7, 20)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("samples") / "ds"
    write_dataset(root, LENGTHS, cameras={"ego": (32, 32), "side": (32, 48)},
                  embodiments=["human_mano", "franka_inspire", "human_mano"])
    return root


@pytest.mark.parametrize("chunk, history, stride", [(32, 4, 8), (8, 2, 1), (24, 4, 4), (5, 3, 2)])
def test_windows_at_episode_starts_and_ends(root, tmp_path, chunk, history, stride):
    ds = TactileChunkDataset(root, chunk=chunk, history=history, stride=stride, image_size=(32, 32),
                             cameras=[lf.image_feature("ego")], val_fraction=0.0, cache_dir=tmp_path)
    assert len(ds) == sum(LENGTHS)
    batch = ds.__getitems__(list(range(len(ds))))
    keys.validate_ttp_tensordict(batch, require_instruction=True)
    assert batch[keys.IMAGE_KEY].shape == (len(ds), 1, 3, 32, 32)
    assert batch[keys.ACTION_CHUNK_KEY].shape == (len(ds), chunk, 200)
    assert batch[keys.TACTILE_HISTORY_KEY].shape == (len(ds), history, 2, 351)
    ep, t = batch[keys.EPISODE_KEY], batch[keys.FRAME_KEY]
    T = torch.tensor(LENGTHS)[ep]  # [M]
    # every frame of every episode, once
    assert sorted(zip(ep.tolist(), t.tolist(), strict=True)) == [(e, f) for e, n in enumerate(LENGTHS) for f in range(n)]
    k = torch.arange(chunk)
    future = t[:, None] + k  # [M, K]
    want_pad = future >= T[:, None]
    assert torch.equal(batch[keys.ACTION_IS_PAD_KEY], want_pad)
    last = torch.minimum(future, T[:, None] - 1)  # padded steps repeat the last frame
    torch.testing.assert_close(batch[keys.ACTION_CHUNK_KEY][..., 0], (ep[:, None] * 1000 + last).float())
    torch.testing.assert_close(batch[keys.TACTILE_CHUNK_KEY][..., 0, 0], last.float() / 1000)
    past = t[:, None] - stride * torch.arange(history - 1, -1, -1)  # [M, L], oldest first
    assert torch.equal(batch[keys.TACTILE_HISTORY_IS_PAD_KEY], past < 0)
    torch.testing.assert_close(batch[keys.TACTILE_HISTORY_KEY][..., 0, 0], past.clamp(min=0).float() / 1000)
    torch.testing.assert_close(batch[keys.STATE_KEY][:, 0], (ep * 1000 + t).float())
    torch.testing.assert_close(batch[keys.TACTILE_KEY], batch[keys.TACTILE_CHUNK_KEY][:, 0])
    torch.testing.assert_close(batch[keys.TACTILE_KEY], batch[keys.TACTILE_HISTORY_KEY][:, -1])
    assert batch[keys.STATE_MASK_KEY].sum(-1).tolist() == (20 + ep % 3).tolist()
    assert batch[keys.TACTILE_AVAILABLE_KEY][:, 1].tolist() == (ep % 2 == 0).tolist()
    emb = {0: embodiment_id("human_mano"), 1: embodiment_id("franka_inspire"), 2: embodiment_id("human_mano")}
    assert batch[keys.EMBODIMENT_KEY].tolist() == [emb[e] for e in ep.tolist()]
    assert list(batch[keys.INSTRUCTION_KEY]) == [f"task number {e % 2}" for e in ep.tolist()]


def test_images_are_the_decoded_resized_frames(root, tmp_path):
    ds = TactileChunkDataset(root, chunk=4, history=2, stride=1, image_size=(16, 24), val_fraction=0.0,
                             cache_dir=tmp_path)
    reader = open_dataset(root)
    i = [n for n in range(len(ds)) if ds[n][keys.EPISODE_KEY] == 2 and ds[n][keys.FRAME_KEY] == 5][0]
    sample = ds[i]
    assert sample.batch_size == torch.Size([])
    assert isinstance(sample[keys.INSTRUCTION_KEY], str)
    for v, cam in enumerate(lf.image_feature(c) for c in ("ego", "side")):
        want = resize_frames(reader.frames(2, cam), (16, 24))[5]
        assert torch.equal(sample[keys.IMAGE_KEY][v], want)


def test_split_by_episode_and_fraction():
    train = split_episodes(50, split="train", val_fraction=0.2, seed=3)
    val = split_episodes(50, split="val", val_fraction=0.2, seed=3)
    assert len(val) == 10 and not set(train) & set(val) and sorted(train + val) == list(range(50))
    assert split_episodes(50, split="train", val_fraction=0.2, seed=3) == train
    assert split_episodes(50, split="val", val_fraction=0.2, seed=4) != val
    sub = split_episodes(50, split="train", val_fraction=0.2, fraction=0.25, seed=3)
    assert len(sub) == 10 and set(sub) <= set(train)
    assert sub == split_episodes(50, split="train", val_fraction=0.2, fraction=0.25, seed=3)
    assert split_episodes(2, split="val", val_fraction=0.1) != []  # at least one val episode
    with pytest.raises(ValueError, match="fraction"):
        split_episodes(5, split="train", val_fraction=0.1, fraction=0.0)


def test_a_test_split_is_the_same_for_every_seed_and_in_no_other_split():
    test = split_episodes(50, split="test", val_fraction=0.2, test_fraction=0.1, seed=3)
    assert len(test) == 5
    assert test == split_episodes(50, split="test", val_fraction=0.1, test_fraction=0.1, seed=9)
    for seed in (3, 4):
        kw = dict(val_fraction=0.2, test_fraction=0.1, seed=seed)
        train, val = (split_episodes(50, split=s, **kw) for s in ("train", "val"))
        assert sorted(train + val + test) == list(range(50)) and len(val) == 9
        sub = split_episodes(50, split="train", fraction=0.1, **kw)
        assert set(sub) <= set(train) and not set(sub) & set(test)
    # without a test split the splits are those of before (the README's validation numbers)
    assert split_episodes(50, split="val", val_fraction=0.2, seed=3, test_fraction=0.0) == \
        split_episodes(50, split="val", val_fraction=0.2, seed=3)
    with pytest.raises(ValueError, match="needs test_fraction > 0"):
        split_episodes(50, split="test", val_fraction=0.2)
    with pytest.raises(ValueError, match="val_fraction \\+ test_fraction < 1"):
        split_episodes(50, split="train", val_fraction=0.6, test_fraction=0.5)


def test_dataset_split_and_dataloader(root, tmp_path):
    kw = dict(chunk=4, history=2, stride=1, image_size=(16, 16), val_fraction=0.34, cache_dir=tmp_path, seed=1)
    train = TactileChunkDataset(root, split="train", **kw)
    val = TactileChunkDataset(root, split="val", **kw)
    tr_eps = set(train.__getitems__(range(len(train)))[keys.EPISODE_KEY].tolist())
    va_eps = set(val.__getitems__(range(len(val)))[keys.EPISODE_KEY].tolist())
    assert tr_eps.isdisjoint(va_eps) and tr_eps | va_eps == {0, 1, 2}
    for workers in (0, 1):
        dl = make_dataloader(train, batch_size=8, num_workers=workers, shuffle=True, seed=0,
                             drop_last=True, multiprocessing_context="fork" if workers else None)
        batches = list(dl)
        assert len(batches) == len(train) // 8
        assert all(b.batch_size == torch.Size([8]) for b in batches)
        assert len(batches[0][keys.INSTRUCTION_KEY]) == 8
    again = [b[keys.FRAME_KEY] for b in make_dataloader(train, batch_size=8, seed=0)]
    first = [b[keys.FRAME_KEY] for b in make_dataloader(train, batch_size=8, seed=0)]
    assert all(torch.equal(a, b) for a, b in zip(again, first, strict=True))


def test_cache_is_reused_and_rebuilt_when_stale(tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, (6, 5), cameras={"ego": (32, 32)})
    cache = tmp_path / "cache"
    TactileChunkDataset(root, chunk=2, history=1, stride=1, image_size=(16, 16), val_fraction=0, cache_dir=cache)
    (entry,) = list(cache.iterdir())
    stamp = (entry / "episodes.json").stat().st_mtime_ns
    TactileChunkDataset(root, chunk=2, history=1, stride=1, image_size=(16, 16), val_fraction=0, cache_dir=cache)
    assert list(cache.iterdir()) == [entry] and (entry / "episodes.json").stat().st_mtime_ns == stamp
    TactileChunkDataset(root, chunk=2, history=1, stride=1, image_size=(8, 8), val_fraction=0, cache_dir=cache)
    assert len(list(cache.iterdir())) == 2  # another image size, another cache
    # the data change: the stale cache is not used
    path = open_dataset(root).episodes[0].data_file
    rewrite_column(path, lf.TACTILE_LEFT, lambda a: np.full_like(a, 0.25))
    ds = TactileChunkDataset(root, chunk=2, history=1, stride=1, image_size=(16, 16), val_fraction=0, cache_dir=cache)
    assert len(list(cache.iterdir())) == 3
    torch.testing.assert_close(ds[0][keys.TACTILE_KEY][0], torch.full((351,), 0.25))
    assert not [p for p in cache.iterdir() if ".tmp-" in p.name]


def _corrupt(root, case):
    ds = open_dataset(root)
    path = ds.episodes[1].data_file
    if case == "nan":
        def edit(a):
            a[6 + 2, 5] = np.nan  # episode 1 frame 2 (episode 0 has 6 frames)
            return a
        rewrite_column(path, lf.TACTILE_RIGHT, edit)
        return rf"{path}: episode 1 frame 2 key observation.tactile.right: non-finite"
    if case == "shape":
        rewrite_column(path, lf.STATE, lambda a: a[:, :199])
        return rf"{path}: episode 0 key observation.state: wrong shape: expected \[T, 200\], got \[6, 199\]"
    if case == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 3])
        return rf"{path}: episode 0: unreadable parquet"
    if case == "embodiment":
        set_episode_field(root, 1, lf.EMBODIMENT_COLUMN, "octopus")
        return r"episode 1 key embodiment: unknown embodiment 'octopus'; known embodiments: human_mano"
    if case == "short video":
        from ttp_rl.data.video import VideoFileWriter, decode_frames
        video, _ = ds.episodes[1].videos[lf.image_feature("ego")]
        frames = decode_frames(video, fps=30)
        with VideoFileWriter(video, fps=30, height=32, width=32) as vw:
            vw.write(frames[:-2])
        drop_video_checksums(root)  # else episode 0 is refused first: its file changed
        return rf"{video}: episode 2 key observation.images.ego: .*short video"  # the last episode
    if case == "missing video":
        video, _ = ds.episodes[0].videos[lf.image_feature("ego")]
        video.unlink()
        return rf"{video}: episode 0 key observation.images.ego: .*missing"
    raise AssertionError(case)


@pytest.mark.parametrize("case", ["nan", "shape", "truncated", "embodiment", "short video", "missing video"])
def test_corrupt_input_is_named_never_yielded(tmp_path, case):
    root = tmp_path / "ds"
    write_dataset(root, (6, 5, 4), cameras={"ego": (32, 32)})
    match = _corrupt(root, case)
    with pytest.raises(ValueError, match=match):
        TactileChunkDataset(root, chunk=2, history=1, stride=1, image_size=(16, 16), val_fraction=0,
                            cache_dir=tmp_path / "cache")
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


@pytest.mark.parametrize("case", ["nan", "embodiment", "short video"])
def test_skip_bad_episodes_logs_each(tmp_path, case, caplog):
    root = tmp_path / "ds"
    write_dataset(root, (6, 5, 4), cameras={"ego": (32, 32)})
    bad = 2 if case == "short video" else 1
    _corrupt(root, case)
    with caplog.at_level(logging.WARNING, logger="ttp_rl.data.cache"):
        ds = TactileChunkDataset(root, chunk=2, history=1, stride=1, image_size=(16, 16), val_fraction=0,
                                 cache_dir=tmp_path / "cache", skip_bad_episodes=True)
    assert f"skipping episode {bad}" in caplog.text
    eps = ds.__getitems__(range(len(ds)))[keys.EPISODE_KEY]
    assert set(eps.tolist()) == {0, 1, 2} - {bad} and len(ds) == 15 - (5, 4)[bad - 1]
    # the cache built while skipping is not reused silently without the option
    with pytest.raises(ValueError, match=rf"corrupt episode\(s\) \[{bad}\] \(pass skip_bad_episodes=True"):
        TactileChunkDataset(root, chunk=2, history=1, stride=1, image_size=(16, 16), val_fraction=0,
                            cache_dir=tmp_path / "cache")


def test_bad_arguments(root, tmp_path):
    with pytest.raises(ValueError, match="chunk must be an int >= 1"):
        TactileChunkDataset(root, chunk=0, cache_dir=tmp_path)
    with pytest.raises(ValueError, match="camera 'observation.images.top' is not a video feature"):
        TactileChunkDataset(root, cameras=["observation.images.top"], cache_dir=tmp_path)
    ds = TactileChunkDataset(root, chunk=2, history=1, stride=1, image_size=(16, 16), val_fraction=0, cache_dir=tmp_path)
    with pytest.raises(IndexError, match="out of range"):
        ds.__getitems__([len(ds)])


def test_normalizer_mapping_is_applied_per_embodiment(root, tmp_path):
    from ttp_rl.spaces.normalizer import Normalizer

    kw = dict(chunk=4, history=2, stride=1, image_size=(16, 16), val_fraction=0.0, cache_dir=tmp_path)
    raw = TactileChunkDataset(root, **kw)
    batch = raw.__getitems__(range(len(raw)))
    ids = batch[keys.EMBODIMENT_KEY]
    norm = Normalizer.fit(batch[keys.STATE_KEY], embodiment_ids=ids, num_embodiments=6, mode="mean_std")
    ds = TactileChunkDataset(root, normalizer={keys.STATE_KEY: norm, keys.ACTION_CHUNK_KEY: norm}, **kw)
    out = ds.__getitems__(range(len(ds)))
    torch.testing.assert_close(out[keys.STATE_KEY], norm.normalize(batch[keys.STATE_KEY], ids))
    torch.testing.assert_close(out[keys.ACTION_CHUNK_KEY], norm.normalize(batch[keys.ACTION_CHUNK_KEY], ids))
    torch.testing.assert_close(out[keys.TACTILE_KEY], batch[keys.TACTILE_KEY])


def test_pickling_reopens_the_memory_map(root, tmp_path):
    import pickle

    ds = TactileChunkDataset(root, chunk=4, history=2, stride=1, image_size=(16, 16), val_fraction=0.0,
                             cache_dir=tmp_path)
    blob = pickle.dumps(ds)
    assert len(blob) < 20_000  # no frame data travels to spawned workers
    clone = pickle.loads(blob)
    a, b = ds.__getitems__([0, 7, 30]), clone.__getitems__([0, 7, 30])
    assert (a.exclude(keys.INSTRUCTION_KEY) == b.exclude(keys.INSTRUCTION_KEY)).all()
