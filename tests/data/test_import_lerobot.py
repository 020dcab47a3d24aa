"""Native LeRobot datasets into the unified spaces: a gripper arm (AV1 video) and an
Inspire-hand arm with cell-grid touch (PNG images, a custom embodiment file), written in native
units by an independent v3.0 writer, imported, accepted by the checker, exact on the mapped dims,
and trained on for a few steps."""

import sys

import numpy as np
import pytest
import torch
import yaml

from tests.data.native_lerobot import ARM_HAND, arm_hand_source, write_native_v3
from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.check import check_dataset
from ttp_rl.data.import_lerobot import EMBODIMENTS_DIR, import_lerobot
from ttp_rl.data.import_lerobot import main as import_main
from ttp_rl.data.native import native_view
from ttp_rl.data.reader import open_dataset


def _vec(dim):
    return {"dtype": "float32", "shape": [dim], "names": [f"d{i}" for i in range(dim)]}


@pytest.fixture(scope="module", params=["v3.0", "v2.1"])
def gripper_source(tmp_path_factory, request):
    rng = np.random.default_rng(0)
    feats = {"observation.state": _vec(14), "action": _vec(14),
             "observation.images.front": {"dtype": "video", "shape": [32, 32, 3],
                                          "names": ["height", "width", "channels"]}}
    eps = [{"task": f"pick the {c} cube",
            "columns": {"observation.state": rng.normal(size=(T, 14)).astype(np.float32),
                        "action": rng.normal(size=(T, 14)).astype(np.float32),
                        "observation.images.front": rng.integers(0, 255, (T, 32, 32, 3), np.uint8)}}
           for c, T in (("red", 20), ("blue", 24))]
    return write_native_v3(tmp_path_factory.mktemp("native") / "gripper", fps=10, features=feats,
                           episodes=eps, version=request.param), eps


@pytest.fixture(scope="module")
def hand_source(tmp_path_factory):
    return arm_hand_source(tmp_path_factory.mktemp("native"), name="test_import_arm_inspire")


def test_a_gripper_arm_with_av1_video(gripper_source, tmp_path):
    src, eps = gripper_source
    dst = import_lerobot(src, tmp_path / "ttp", embodiment="franka_gripper")
    assert check_dataset(dst) == []
    from ttp_rl.spaces.embodiments import get_embodiment

    emb, ds = get_embodiment("franka_gripper"), open_dataset(dst)
    assert [ds.task(i) for i in range(2)] == ["pick the red cube", "pick the blue cube"]
    for i, ep in enumerate(eps):
        cols = ds.columns(i)
        for key in ("observation.state", "action"):  # exact on the mapped dims
            assert torch.equal(emb.from_unified(cols[key]), torch.from_numpy(ep["columns"][key]))
        assert torch.equal(cols[lf.STATE_MASK], emb.state_mask().expand(len(cols[lf.STATE]), -1))
        assert not cols[lf.TACTILE_AVAILABLE].any()  # no tactile feature given: none available
        frames = ds.frames_numpy(i, lf.image_feature("front"))
        assert frames.shape == (len(cols[lf.STATE]), 32, 32, 3)
    _train_a_few_steps(dst)


def test_an_inspire_arm_with_cell_grid_touch_and_its_own_embodiment(hand_source, tmp_path):
    src, eps, emb_file = hand_source
    dst = tmp_path / "ttp"
    assert import_main([str(src), str(dst), "--embodiment", str(emb_file),
                        "--tactile", "right=observation.tactile.grid:cell_grid"]) == 0
    assert check_dataset(dst) == []
    stored = yaml.safe_load((dst / EMBODIMENTS_DIR / "test_import_arm_inspire.yaml").read_text())
    assert stored["tactile"]["options"]["grids"] == ARM_HAND["tactile"]["options"]["grids"]
    from ttp_rl.spaces.embodiments import get_embodiment
    from ttp_rl.spaces.tactile_robot import embodiment_projector

    emb = get_embodiment("test_import_arm_inspire")
    proj, ds = embodiment_projector(emb), open_dataset(dst)
    for i, ep in enumerate(eps):
        cols = ds.columns(i)
        assert torch.equal(emb.from_unified(cols[lf.STATE]),
                           torch.from_numpy(ep["columns"]["observation.state"]))
        want = proj(torch.from_numpy(ep["columns"]["observation.tactile.grid"]))
        torch.testing.assert_close(cols[lf.TACTILE_RIGHT], want)
        assert cols[lf.TACTILE_AVAILABLE][:, 1].all() and not cols[lf.TACTILE_AVAILABLE][:, 0].any()
        assert ds.frames_numpy(i, lf.image_feature("wrist")).shape[1:] == (16, 16, 3)
    _train_a_few_steps(dst)


def _train_a_few_steps(root):
    from ttp_rl.data.samples import TactileChunkDataset, collate_batch
    from ttp_rl.modules import TTPConfig, make_ttp_policy
    from ttp_rl.objectives.flow_matching import FlowMatchingLoss
    from ttp_rl.train.trainer import train

    config = TTPConfig.tiny(width=32, expert_width=16, depth=2, heads=2, image_size=16,
                            patch_size=8, chunk=4, history=2, max_text_len=24, mpg_projections=8)
    ds = TactileChunkDataset(root, chunk=4, history=2, stride=2, image_size=(16, 16),
                             val_fraction=0.0)
    policy = make_ttp_policy(config)
    loss = FlowMatchingLoss(policy)
    optim = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    before = [p.detach().clone() for p in policy.parameters()]

    def batches(start):
        g = torch.Generator().manual_seed(start)
        while True:
            idx = torch.randint(len(ds), (4,), generator=g).tolist()
            yield collate_batch([ds[j] for j in idx])

    result = train(model=policy, loss_module=loss, optimizer=optim, scheduler=None,
                   batches=batches, total_steps=3, progress=False)
    assert result.steps == 3 and all(np.isfinite(r["loss_action"]) for r in result.history)
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.parameters()))


def test_bad_imports_are_refused_naming_the_key(gripper_source, hand_source, tmp_path, capsys):
    src, _ = gripper_source
    with pytest.raises(ValueError, match=r"key observation.state: shape \[20, 14\], expected "
                                         r"\[T, 19\] \(embodiment 'franka_inspire'"):
        import_lerobot(src, tmp_path / "a", embodiment="franka_inspire")
    assert not (tmp_path / "a").exists()  # nothing half-written under the name
    with pytest.raises(ValueError, match=r"key observation.tactile.right: no such feature"):
        import_lerobot(src, tmp_path / "b", embodiment="franka_gripper",
                       tactile={"right": "observation.tactile.right"})
    with pytest.raises(ValueError, match=r"'franka_gripper' has a 'gripper_gel_pad' sensor, not "
                                         r"'inspire_piezo'"):
        import_lerobot(src, tmp_path / "b2", embodiment="franka_gripper",
                       tactile={"right": "action:inspire_piezo"})
    with pytest.raises(ValueError, match=r"embodiment 'libero' has no sensor on the right hand"):
        import_lerobot(src, tmp_path / "c", embodiment="libero", tactile={"right": "action"})
    hand, _, emb_file = hand_source
    assert import_main([str(hand), str(tmp_path / "d"), "--embodiment", str(emb_file),
                        "--tactile", "right=observation.state"]) == 1
    assert "key observation.state: reading: expected shape [*B, 33]" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()



def test_training_samples_straight_from_the_native_dataset(gripper_source, tmp_path):
    from ttp_rl.data.samples import TactileChunkDataset

    src, eps = gripper_source
    with pytest.raises(ValueError, match=r"a native LeRobot dataset .*native=\{'embodiment': NAME\}"):
        TactileChunkDataset(src, chunk=4, history=2, stride=2, image_size=(16, 16),
                            cache_dir=tmp_path / "c0")
    ds = TactileChunkDataset(src, chunk=4, history=2, stride=2, image_size=(16, 16),
                             val_fraction=0.0, cache_dir=tmp_path / "c1",
                             native={"embodiment": "franka_gripper"})
    sample = ds[0]
    from ttp_rl import keys
    from ttp_rl.spaces.embodiments import get_embodiment

    emb = get_embodiment("franka_gripper")
    state = sample.get(keys.STATE_KEY)  # [200], the first frame's
    assert torch.equal(emb.from_unified(state), torch.from_numpy(eps[0]["columns"]["observation.state"][0]))
    assert not sample.get(keys.TACTILE_AVAILABLE_KEY).any()
    assert not list(src.glob(".ttp_rl_cache"))  # the source folder is left as it was


def test_a_custom_embodiment_travels_with_the_dataset(hand_source, tmp_path):
    import subprocess

    src, _, emb_file = hand_source
    dst = import_lerobot(src, tmp_path / "ttp", embodiment=str(emb_file),
                         tactile={"right": "observation.tactile.grid"})
    proc = subprocess.run([sys.executable, "-m", "ttp_rl.data.check", str(dst)],
                          capture_output=True, text=True, timeout=300)  # a fresh process
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_checker_on_a_native_dataset(gripper_source, hand_source, capsys):
    from ttp_rl.data.check import main as check_main

    src, _ = gripper_source
    problems = check_dataset(src)
    assert len(problems) == 1  # one line, saying what to pass
    assert "a native LeRobot dataset" in str(problems[0]) and "pass --embodiment NAME" in str(problems[0])
    assert check_main([str(src)]) == 1
    assert check_main([str(src), "--embodiment", "franka_gripper"]) == 0
    assert check_main([str(src), "--embodiment", "franka_inspire"]) == 1  # 14 dims, not 19
    assert "expected [T, 19] (embodiment 'franka_inspire'" in capsys.readouterr().out
    hand, _, emb_file = hand_source
    assert check_main([str(hand), "--embodiment", str(emb_file),
                       "--tactile", "right=observation.tactile.grid"]) == 0


def test_unified_vectors_without_masks_as_lerobot_0_4_writes_them(tmp_path):
    """The issue's dataset: 200-D state / action and ttp_rl's two [351] touch features written by
    LeRobot itself, without masks, availability or an embodiment: refused in one line saying to
    pass --embodiment; accepted with it; a value on a dim the embodiment lacks is named."""
    from ttp_rl.data.check import main as check_main
    from ttp_rl.spaces.embodiments import get_embodiment

    emb = get_embodiment("franka_inspire")
    rng = np.random.default_rng(2)
    T = 16
    unified = np.zeros((T, 200), np.float32)
    unified[:, emb.unified_index().numpy()] = rng.normal(size=(T, emb.native_dim))
    feats = {"observation.state": _vec(200), "action": _vec(200),
             lf.TACTILE_LEFT: _vec(351), lf.TACTILE_RIGHT: _vec(351),
             "observation.images.ego": {"dtype": "image", "shape": [16, 16, 3],
                                        "names": ["height", "width", "channels"]}}
    touch = rng.uniform(size=(T, 351)).astype(np.float32)
    cols = {"observation.state": unified, "action": unified, lf.TACTILE_LEFT: touch,
            lf.TACTILE_RIGHT: touch, "observation.images.ego": rng.integers(0, 255, (T, 16, 16, 3),
                                                                             np.uint8)}
    src = write_native_v3(tmp_path / "lerobot", fps=10, features=feats,
                          episodes=[{"task": "wipe the vase", "columns": cols}])
    problems = check_dataset(src)
    assert len(problems) == 1 and "pass --embodiment NAME" in str(problems[0])
    assert check_main([str(src), "--embodiment", "franka_inspire"]) == 0
    view_cols = native_view(src, embodiment="franka_inspire").numpy_columns(0)
    assert view_cols[lf.TACTILE_AVAILABLE].all()  # both touch features exist
    assert np.array_equal(view_cols[lf.STATE], unified)
    stray = unified.copy()
    stray[3, 199] = 1.0
    bad = write_native_v3(tmp_path / "stray", fps=10, features=feats,
                          episodes=[{"task": "wipe", "columns": {**cols, "observation.state": stray}}])
    (p,) = check_dataset(bad, native={"embodiment": "franka_inspire"})
    assert "episode 0 frame 3 key observation.state: a 200-dim (unified) vector with values on " \
           "dims [199]" in str(p)
