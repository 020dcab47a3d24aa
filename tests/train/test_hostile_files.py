"""Files that would run code when unpickled are refused without running it (issue #21, item 3).

Each hostile file is a pickle whose ``__reduce__`` would create a marker file; every loader a user
can point at a file (a checkpoint for ``init=`` or for evaluation, a checkpoint's tensor file, a
normaliser file) must refuse it with an error that names the file, and the marker must not appear.
The MANO loader's own case is in ``tests/hand/test_mano_file.py``.
"""

import os
import pickle

import pytest
import torch

from ttp_rl.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint


class _Evil:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _evil_bytes(marker) -> bytes:
    return pickle.dumps({"model": _Evil(marker)})


@pytest.fixture
def marker(tmp_path):
    path = tmp_path / "pwned"
    yield path
    assert not path.exists(), "a hostile pickle was executed"


def test_a_pickled_pt_file_given_as_a_checkpoint_is_refused(tmp_path, marker):
    from ttp_rl.modules import TTPConfig, make_ttp_policy
    from ttp_rl.train.pretrained import load_pretrained

    pt = tmp_path / "model.pt"
    pt.write_bytes(_evil_bytes(marker))
    with pytest.raises(CheckpointError, match="model.pt.*not a ttp_rl checkpoint"):
        load_checkpoint(pt)
    cfg = TTPConfig.tiny(width=32, expert_width=16, depth=1, heads=2, image_size=8, patch_size=8,
                         chunk=4, history=2, max_text_len=64)
    with pytest.raises(CheckpointError, match="model.pt"):
        load_pretrained(make_ttp_policy(cfg), pt, config=cfg)


def test_a_pickle_in_place_of_a_checkpoints_tensors_is_refused(tmp_path, marker):
    from ttp_rl.envs.checkpoint_policy import load_checkpoint_policy

    root = tmp_path / "run" / "checkpoints"
    save_checkpoint(root, step=1, model_state={"w": torch.zeros(2)}, include_rng=False)
    (tensors,) = list(root.glob("*/model.safetensors"))
    tensors.write_bytes(_evil_bytes(marker))
    with pytest.raises(CheckpointError, match="cannot read tensors"):
        load_checkpoint(root)
    with pytest.raises(CheckpointError):
        load_checkpoint_policy(tmp_path / "run")


def test_a_pickle_given_as_a_normaliser_file_is_refused(tmp_path, marker):
    from ttp_rl.spaces.normalizer import Normalizer

    path = tmp_path / "norm.safetensors"
    path.write_bytes(_evil_bytes(marker))
    with pytest.raises(ValueError, match="norm.safetensors.*not a safetensors file"):
        Normalizer.from_safetensors(path)
