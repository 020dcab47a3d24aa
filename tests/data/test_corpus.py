"""The embedded pre-training corpus: the human part and the simulated robot part in one
LeRobot dataset (``sim``: ManiSkill and MuJoCo run here)."""

import numpy as np
import pytest

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.corpus import DEFAULT_MIX, corpus_name, ensure_corpus, generate_corpus
from ttp_rl.data.interndata_tac import read_sidecar
from ttp_rl.data.reader import open_dataset
from ttp_rl.data.samples import TactileChunkDataset
from ttp_rl.data.sim_corpus import SIM_VERSION
from ttp_rl.data.synthetic import DEFAULT_VERSION
from ttp_rl.keys import ACTION_CHUNK_KEY, EMBODIMENT_KEY, TACTILE_CHUNK_KEY

MIX = {"human": 2, "sim": 2}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return generate_corpus(tmp_path_factory.mktemp("corpus") / "c", mix=MIX, seed=0,
                           image_size=32, workers=1)


@pytest.mark.sim
def test_one_dataset_holds_both_parts(corpus, tmp_path):
    ds = open_dataset(corpus)
    assert ds.num_episodes == 4 and ds.fps == 10
    assert [ds.embodiment(i) for i in range(4)][:2] == ["human_mano", "human_mano"]
    assert {ds.embodiment(i) for i in (2, 3)} <= {"franka_gripper", "franka_inspire"}
    for ep in (2, 3):  # the robot episodes: zeros in the MANO features, their sidecars kept
        cols = ds.numpy_columns(ep)
        assert not cols[lf.mano_feature("right", "hand_pose")].any()
        assert not cols[lf.STATE_MASK][:, :].all()  # masked to the robot's dims
        patches = read_sidecar(corpus / "sidecars" / f"episode_{ep:06d}.parquet",
                               num_frames=ds.episodes[ep].length)
        assert len(patches["frame"]) > 0
        touched = cols[lf.TACTILE_RIGHT].max(axis=1) > 0  # [T]
        assert touched[np.unique(patches["frame"][patches["force"] > 0])].all()
    assert not (corpus / "sidecars" / "episode_000000.parquet").exists()  # human: none
    samples = TactileChunkDataset(corpus, chunk=8, history=2, stride=2, val_fraction=0.0,
                                  cache_dir=tmp_path / "cache")  # fmt: skip
    batch = samples.__getitems__([0, len(samples) - 1])  # a human and a robot frame
    assert batch[ACTION_CHUNK_KEY].shape == (2, 8, 200)
    assert batch[TACTILE_CHUNK_KEY].shape == (2, 8, 2, 351)
    assert batch[EMBODIMENT_KEY][0] != batch[EMBODIMENT_KEY][1]


def test_mixes_are_named_and_checked():
    assert corpus_name({"human": 200, "sim": 0}) == DEFAULT_VERSION  # the human part alone
    assert corpus_name(DEFAULT_MIX) != corpus_name({"human": 200, "sim": 12})
    assert corpus_name(DEFAULT_MIX, seed=1) != corpus_name(DEFAULT_MIX)
    assert f"-sim{SIM_VERSION}-" in corpus_name(DEFAULT_MIX)  # new sim data: a new cache
    with pytest.raises(KeyError, match=r"parts \['robots'\] are unknown"):
        corpus_name({"human": 2, "robots": 3})
    with pytest.raises(ValueError, match="not all 0"):
        corpus_name({"human": 0, "sim": 0})


@pytest.mark.sim
def test_ensure_corpus_generates_once(tmp_path, monkeypatch):
    import ttp_rl.data.corpus as corpus_mod

    calls = []
    real = corpus_mod.generate_corpus

    def counting(out, **kw):
        calls.append(out)
        return real(out, **{**kw, "image_size": 16, "workers": 1})

    monkeypatch.setattr(corpus_mod, "generate_corpus", counting)
    mix = {"human": 1, "sim": 0}  # the caching, not the parts (the fixture generates those)
    path = ensure_corpus(mix, cache_dir=tmp_path)
    assert path == tmp_path / corpus_name(mix) and (path / lf.INFO_PATH).exists()
    assert ensure_corpus(mix, cache_dir=tmp_path) == path and len(calls) == 1
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no staging folder left
