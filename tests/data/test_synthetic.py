"""The embedded default dataset generator (MuJoCo offscreen rendering: marked ``sim``)."""

import numpy as np
import pytest

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data import synthetic
from ttp_rl.data.check import check_dataset
from ttp_rl.data.reader import open_dataset
from ttp_rl.data.samples import TactileChunkDataset
from ttp_rl.data.synthetic import SyntheticGenerator, ensure_default_dataset, generate_dataset
from ttp_rl.data.synthetic_tasks import VERBS
from ttp_rl.keys import ACTION_CHUNK_KEY, HAND_NAMES, TACTILE_CHUNK_KEY, validate_ttp_tensordict
from ttp_rl.spaces.action import slot

pytestmark = pytest.mark.sim
RIGHT, LEFT = HAND_NAMES.index("right"), HAND_NAMES.index("left")


@pytest.fixture(scope="module")
def generator():
    with SyntheticGenerator(seed=7, image_size=64) as gen:
        yield gen


def test_same_seed_identical_different_seed_different(generator):
    a = generator.episode(0)
    with SyntheticGenerator(seed=7, image_size=64) as again:
        b = again.episode(0)
    assert a.task == b.task and set(a.frames) == set(b.frames)
    for key in a.frames:
        assert np.array_equal(a.frames[key], b.frames[key]), key
    with SyntheticGenerator(seed=8, image_size=64) as other:
        c = other.episode(0)
    assert a.task != c.task or not np.array_equal(a.frames[lf.STATE], c.frames[lf.STATE])


def _episode_of(generator, side):
    """The first episode of ``generator`` whose acting hand is ``side``."""
    for i in range(40):
        if generator.spec(i).side == side:
            return generator.episode(i)
    raise AssertionError(f"no {side}-hand episode among the first 40")


@pytest.mark.parametrize("side", ["right", "left"])
def test_episode_contents(generator, side):
    ep = _episode_of(generator, side)
    f = ep.frames
    t = f[lf.STATE].shape[0]
    other = "left" if side == "right" else "right"
    pre = "" if side == "right" else "left_"  # the unified slots: the right hand's are unprefixed
    assert 35 <= t <= 110
    assert f[lf.image_feature("ego")].shape == (t, 64, 64, 3)
    # the other hand is absent: masked out of state/action, tactile unavailable and zero
    assert not f[lf.STATE_MASK][:, slot(f"{other}_theta")].any()
    assert f[lf.STATE_MASK][:, slot(f"{side}_theta")].all()
    assert f[lf.STATE_MASK][:, slot(f"{side}_beta")].all()
    assert not f[lf.ACTION_MASK][:, slot(f"{side}_beta")].any()  # state-only slot
    assert f[lf.ACTION_MASK][:, slot(f"{pre}eef_position")].all()
    assert (f[lf.TACTILE_AVAILABLE] == [side == "left", side == "right"]).all()
    assert not f[lf.TACTILE_BY_HAND[other]].any() and f[lf.TACTILE_BY_HAND[side]].any()
    assert not f[lf.mano_feature(other, "hand_pose")].any()
    # the action is the next frame's state
    am = f[lf.ACTION_MASK][0]
    assert np.array_equal(f[lf.ACTION][:-1][:, am], f[lf.STATE][1:][:, am])
    # MANO parameters sit in the unified slots
    assert np.allclose(f[lf.STATE][:, slot(f"{side}_theta")],
                       f[lf.mano_feature(side, "hand_pose")])
    assert np.allclose(f[lf.STATE][:, slot(f"{pre}eef_position")],
                       f[lf.mano_feature(side, "transl")])
    # the hand moves: wrist travels, images change
    travel = np.linalg.norm(np.diff(f[lf.mano_feature(side, "transl")], axis=0), axis=1).sum()
    assert travel > 0.1
    img = f[lf.image_feature("ego")].astype(np.int16)
    assert np.abs(img - img[0]).mean(axis=(1, 2, 3)).max() > 1.0  # the hand comes into view


def test_a_two_handed_episode_carries_both_hands(generator):
    ep = _episode_of(generator, "both")
    f = ep.frames
    assert f[lf.TACTILE_AVAILABLE].all()
    assert f[lf.STATE_MASK][:, slot("left_theta")].all() and f[lf.STATE_MASK][:, slot("right_theta")].all()
    for side in ("right", "left"):  # both hands touch the object at some frame
        assert f[lf.TACTILE_BY_HAND[side]].max(axis=1).max() > 0, side
    assert ep.task.split()[0] in ("lift", "hold")


def test_contacts_start_after_approach_and_grasps_touch(generator):
    touched = 0
    for i in range(8):
        ep = generator.episode(i)
        contact = np.zeros(ep.frames[lf.STATE].shape[0], bool)
        for side in ("right", "left"):
            contact |= ep.frames[lf.TACTILE_BY_HAND[side]].max(axis=1) > 0  # [T]
        assert not contact[:5].any(), f"episode {i} ({ep.task!r}) touches during the reach"
        touched += bool(contact.any())
        assert ep.spec.verb in VERBS and ep.task.split()[0] == ep.spec.verb
    assert touched >= 7


def test_small_dataset_reads_back(tmp_path):
    root = generate_dataset(tmp_path / "ds", episodes=2, seed=3, workers=1)
    ds = open_dataset(root)
    assert ds.num_episodes == 2 and ds.fps == synthetic.DEFAULT_FPS
    with SyntheticGenerator(seed=3) as gen:
        ep = gen.episode(1)
    cols = ds.numpy_columns(1)
    assert np.array_equal(cols[lf.STATE], ep.frames[lf.STATE])
    assert np.array_equal(cols[lf.TACTILE_RIGHT], ep.frames[lf.TACTILE_RIGHT])
    assert ds.task(1) == ep.task and ds.embodiment(1) == "human_mano"
    frames = ds.frames_numpy(1, lf.image_feature("ego"))
    assert frames.shape == ep.frames[lf.image_feature("ego")].shape
    # lossy video, but close to what was rendered
    err = np.abs(frames.astype(np.int16) - ep.frames[lf.image_feature("ego")]).mean()
    assert err < 6.0
    # the data check passes (videos decoded) and the training sampler opens it
    assert [str(p) for p in check_dataset(root, decode=True)] == []
    samples = TactileChunkDataset(root, chunk=32, history=4, stride=8, val_fraction=0.0,
                                  cache_dir=tmp_path / "cache")  # fmt: skip
    assert len(samples) == ds.num_frames
    batch = samples.__getitems__([0, len(samples) - 1])
    validate_ttp_tensordict(batch)
    assert batch[ACTION_CHUNK_KEY].shape == (2, 32, 200)
    assert batch[TACTILE_CHUNK_KEY].shape == (2, 32, 2, 351)


def test_ensure_default_dataset_generates_once(tmp_path, monkeypatch):
    monkeypatch.setattr(synthetic, "DEFAULT_EPISODES", 1)
    path = ensure_default_dataset(tmp_path)
    assert path == tmp_path / synthetic.DEFAULT_VERSION
    info = path / lf.INFO_PATH
    stamp = info.stat().st_mtime_ns
    assert ensure_default_dataset(tmp_path) == path and info.stat().st_mtime_ns == stamp
    assert [p.name for p in tmp_path.iterdir()] == [synthetic.DEFAULT_VERSION]  # no temp left
    monkeypatch.setenv("TTP_RL_CACHE", str(tmp_path / "cache"))
    assert synthetic.default_cache_dir() == tmp_path / "cache" / "datasets"


def test_ensure_default_dataset_refuses_a_broken_folder(tmp_path):
    (tmp_path / synthetic.DEFAULT_VERSION).mkdir()
    with pytest.raises(FileExistsError, match="no meta/info.json"):
        ensure_default_dataset(tmp_path)


@pytest.mark.slow
def test_worker_processes_write_the_same_dataset(tmp_path):
    one = open_dataset(generate_dataset(tmp_path / "one", episodes=3, seed=5, workers=1))
    two = open_dataset(generate_dataset(tmp_path / "two", episodes=3, seed=5, workers=2))
    for ep in range(3):
        a, b = one.numpy_columns(ep), two.numpy_columns(ep)
        assert one.task(ep) == two.task(ep)
        for key in a:
            assert np.array_equal(a[key], b[key]), (ep, key)
        # the rendered frames are identical (test above); libx264's multi-threaded encoder is
        # not bit-reproducible run to run, so the decoded videos agree only up to coding noise
        video = lf.image_feature("ego")
        diff = one.frames_numpy(ep, video).astype(np.int16) - two.frames_numpy(ep, video)
        assert np.abs(diff).mean() < 2.0


def test_the_corpus_touches_every_finger_and_the_palm_of_both_hands():
    """The human part's contact statistics over 60 episodes (seed 0): every finger and the palm
    of both hands touched, fingertips above the palm; the verbs led by grasp."""
    from collections import Counter

    from ttp_rl.data.stats import DatasetStats, instruction_prefix, region_means

    total, count, prefixes, frames = np.zeros((2, 351)), np.zeros(2, np.int64), Counter(), 0
    with SyntheticGenerator(seed=0, image_size=16) as gen:
        for i in range(60):
            ep = gen.episode(i)
            avail = ep.frames[lf.TACTILE_AVAILABLE]  # [T, 2]
            for h, hand in enumerate(HAND_NAMES):
                total[h] += ep.frames[lf.TACTILE_BY_HAND[hand]][avail[:, h]].sum(axis=0)
                count[h] += int(avail[:, h].sum())
            prefixes[instruction_prefix(ep.task)] += 1
            frames += len(avail)
    stats = DatasetStats(total / count[:, None], count, frames, 60, prefixes)
    means = region_means(stats)
    for hand in ("left", "right"):
        assert all(means[hand][g] > 0 for g in ("thumb", "index", "middle", "ring", "little",
                                                 "palm")), (hand, means[hand])
        assert means[hand]["fingertips"] > means[hand]["palm"], (hand, means[hand])
    assert count[RIGHT] > count[LEFT] > 0  # both hands, the right stronger
    assert prefixes.most_common(1)[0][0] == "grasp" and len(prefixes) >= 8, prefixes
