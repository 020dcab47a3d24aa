"""The simulated robot corpus: scripted ManiSkill episodes -> sidecars -> a LeRobot dataset.

One corpus of one episode per scene is generated once (module fixture, about 35 s on the
project's 2-core CPU), and its first episode again, alone, for the determinism check.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from ttp_rl import keys
from ttp_rl.data import lerobot_format as lf

SEED = 3
VERBS = {"pick_cube": "pick", "stack_cube": "stack", "push_cube": "push", "inspire_tilt": "tilt"}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    from ttp_rl.data.sim_corpus import run_sim_corpus
    from ttp_rl.data.sim_corpus_scenes import SCENES

    root = tmp_path_factory.mktemp("sim") / "corpus"
    summary = run_sim_corpus(root, episodes=len(SCENES), seed=SEED)
    return root, summary


def _dataset(root):
    from ttp_rl.data.reader import open_dataset

    return open_dataset(root)


def _col(ds, episode: int, key: str) -> np.ndarray:
    """One numeric feature of an episode, ``[T, *shape]``."""
    return ds.numpy_columns(episode, [key])[key]


@pytest.mark.sim
def test_dataset_holds_one_episode_per_scene(corpus):
    from ttp_rl.data.sim_corpus_scenes import SCENES

    root, summary = corpus
    ds = _dataset(root)
    names = list(SCENES)
    assert ds.num_episodes == len(names) == summary.episodes
    assert summary.per_scene == {n: 1 for n in names} and summary.skipped_blowups == 0
    assert sum(len(_col(ds, i, lf.STATE)) for i in range(len(names))) == summary.frames
    for i, name in enumerate(names):
        assert ds.embodiment(i) == SCENES[name].embodiment
        assert ds.task(i).split()[0] == VERBS[name], ds.task(i)
        state = _col(ds, i, lf.STATE)  # [T, 200]
        mask = _col(ds, i, lf.STATE_MASK)
        assert np.isfinite(state).all() and (state[:, ~mask[0]] == 0).all()
        assert mask[:, :].any(1).all() and (mask == mask[:1]).all()
        assert np.isfinite(_col(ds, i, lf.ACTION)).all()
    frames = ds.frames(0, lf.image_feature("ego"))
    assert frames.shape[1:] == (64, 64, 3) and frames.dtype == torch.uint8
    assert float(frames.float().std()) > 1.0  # a rendered scene, not a blank image


@pytest.mark.sim
def test_sidecars_match_the_tactile(corpus, tmp_path):
    from ttp_rl.data.interndata_tac import read_sidecar, write_sidecar
    from ttp_rl.data.sim_corpus import sidecar_path

    root, summary = corpus
    ds = _dataset(root)
    left, right = keys.HAND_NAMES.index("left"), keys.HAND_NAMES.index("right")
    touched = 0
    for i in range(ds.num_episodes):
        tactile = _col(ds, i, lf.TACTILE_RIGHT)  # [T, 351]
        T = len(tactile)
        patches = read_sidecar(sidecar_path(root, i), num_frames=T)
        assert set(patches["arm"].tolist()) <= {"right"}
        again = read_sidecar(write_sidecar(tmp_path / f"{i}.parquet", patches), num_frames=T)
        for key, value in patches.items():
            np.testing.assert_array_equal(again[key], value, err_msg=key)
        forced = np.unique(patches["frame"][patches["force"] > 0])
        assert (tactile[forced].sum(1) > 0).all(), f"episode {i}: force without touch"
        assert (patches["force"] >= 0).all() and (patches["distance"] < 0.01).all()
        available = _col(ds, i, lf.TACTILE_AVAILABLE)  # [T, 2]
        assert available[:, right].all() and not available[:, left].any()
        assert (_col(ds, i, lf.TACTILE_LEFT) == 0).all()
        touched += len(forced)
    assert touched == summary.contact_frames > 0


@pytest.mark.sim
def test_normals_point_from_the_gripper_to_the_cube(corpus):
    """Pick episode: each finger presses the cube; its patches' normals point into the cube,
    i.e. toward the other finger (the patches of the two fingers face each other)."""
    from ttp_rl.data.interndata_tac import read_sidecar
    from ttp_rl.data.sim_corpus import sidecar_path

    root, _ = corpus
    ds = _dataset(root)
    T = len(_col(ds, 0, lf.STATE))
    p = read_sidecar(sidecar_path(root, 0), num_frames=T)
    forced = p["force"] > 1.0
    assert forced.sum() >= 4
    for t in np.unique(p["frame"][forced]):
        rows = forced & (p["frame"] == t)
        centre = p["position"][rows].mean(0)
        to_centre = centre - p["position"][rows]  # [P, 3]
        facing = np.einsum("pi,pi->p", p["normal"][rows], to_centre)
        far = np.linalg.norm(to_centre, axis=1) > 0.01  # the points on either finger
        assert (facing[far] > 0).all(), f"frame {t}: a normal points away from the cube"


@pytest.mark.sim
def test_same_seed_same_arrays(corpus, tmp_path):
    from ttp_rl.data.interndata_tac import read_sidecar
    from ttp_rl.data.sim_corpus import generate_sim_corpus, sidecar_path

    root, _ = corpus
    again = generate_sim_corpus(tmp_path / "again", episodes=1, seed=SEED)
    a, b = _dataset(root), _dataset(again)
    for key in (lf.STATE, lf.ACTION, lf.TACTILE_RIGHT, lf.TACTILE_AVAILABLE):
        np.testing.assert_array_equal(_col(a, 0, key), _col(b, 0, key), err_msg=key)
    T = len(_col(a, 0, lf.STATE))
    pa, pb = (read_sidecar(sidecar_path(r, 0), num_frames=T) for r in (root, again))
    for key in pa:
        np.testing.assert_array_equal(pa[key], pb[key], err_msg=key)


@pytest.mark.sim
def test_a_training_sample_builds(corpus, tmp_path):
    from ttp_rl.data.samples import TactileChunkDataset

    root, _ = corpus
    ds = TactileChunkDataset(root, chunk=8, history=2, stride=2, image_size=(32, 32),
                             val_fraction=0.0, cache_dir=tmp_path / "cache")  # fmt: skip
    assert len(ds) > 0
    sample = ds[0]
    assert sample[keys.IMAGE_KEY].shape == (1, 3, 32, 32)
    assert sample[keys.ACTION_CHUNK_KEY].shape == (8, 200)
    assert sample[keys.TACTILE_HISTORY_KEY].shape == (2, 2, 351)
    assert sample[keys.STATE_KEY].shape == (200,)


def test_bad_arguments_are_refused(tmp_path):
    from ttp_rl.data.sim_corpus import run_sim_corpus

    with pytest.raises(ValueError, match="episodes"):
        run_sim_corpus(tmp_path / "a", episodes=0, seed=0)
    with pytest.raises(KeyError, match="unknown scene"):
        run_sim_corpus(tmp_path / "b", episodes=1, seed=0, scenes=["PlugIn"])


def test_import_is_light():
    code = ("import sys, ttp_rl.data.sim_corpus, ttp_rl.data.sim_corpus_scenes; "
            "assert 'sapien' not in sys.modules and 'mani_skill' not in sys.modules")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ})
