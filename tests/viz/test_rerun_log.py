"""Rollouts and predictions logged to .rrd files: verified by rerun and read back through its API."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import NonTensorData, TensorDict

from ttp_rl import keys
from ttp_rl.spaces.action import slot
from ttp_rl.spaces.embodiments import embodiment_id
from ttp_rl.viz import rerun_log as rl
from ttp_rl.viz.heatmap import colormap_table
from ttp_rl.viz.rollout import log_predictions, log_rollout

T, K = 12, 4


def _arrays(g: torch.Generator) -> dict:
    return {
        "images": {"front": torch.randint(0, 256, (T, 3, 16, 20), dtype=torch.uint8, generator=g),
                   "wrist": torch.rand(T, 16, 16, 3, generator=g)},
        "tactile": torch.rand(T, 2, 351, generator=g),
        "tactile_available": torch.tensor([[True, True]] * T),
        "state": torch.zeros(T, 200),
        "action": torch.randn(T, 200, generator=g) * 0.01,
        "pred_action": torch.randn(T, K, 200, generator=g) * 0.01,
        "pred_tactile": torch.rand(T, K, 2, 351, generator=g),
        "contact_points": [torch.rand(p, 3, generator=g) for p in (np.arange(T) % 3)],
        "contact_forces": [torch.rand(p, 3, generator=g) for p in (np.arange(T) % 3)],
        "metrics": {"distance": torch.linspace(1, 0, T), "forces": torch.rand(T, 3, generator=g)},
        "success": torch.arange(T) > 8,
    }


def test_logged_rollout_verifies_and_has_every_entity_and_step(tmp_path, hands, rrd):
    g = torch.Generator().manual_seed(0)
    path = log_rollout(tmp_path / "roll.rrd", **_arrays(g), instruction="open the drawer",
                       embodiment="franka_inspire", hands=hands)
    rrd.verify(path)
    steps = rrd.steps(path)
    every = set(range(T))
    expected_per_step = [
        f"/{rl.CAMERA_ROOT}/front", f"/{rl.CAMERA_ROOT}/wrist",
        *(f"/{root}/{side}" for root in (rl.HANDS_MEASURED, rl.HANDS_PREDICTED, rl.TACTILE_CHUNK)
          for side in ("left", "right")),
        f"/{rl.TRAJECTORY_PREDICTED}/right_eef",
        f"/{rl.ACTION_PREDICTED}/eef_position", f"/{rl.ACTION_PREDICTED}/dexhand_position",
        f"/{rl.ACTION_TARGET}/arm_joint_position",
        f"/{rl.METRICS}/distance", f"/{rl.METRICS}/forces", f"/{rl.SUCCESS}", f"/{rl.CONTACTS}",
    ]
    for entity in expected_per_step:
        assert steps.get(entity) == every, (entity, steps.get(entity))
    assert steps[f"/{rl.INSTRUCTION}"] == {0}
    assert steps[f"/{rl.STATUS}"] == {0, 9}  # success flips at step 9
    # franka_inspire has one right arm: no left slots, no human-hand trajectories
    assert f"/{rl.ACTION_PREDICTED}/left_eef_position" not in steps
    assert f"/{rl.TRAJECTORY_PREDICTED}/right" not in steps
    # rest display: triangles and positions static, colours per step, following the touch
    colours = rrd.component(path, f"/{rl.HANDS_MEASURED}/right", "Mesh3D:vertex_colors")
    assert len(colours) == T and len(colours[0]) == 778


def test_mesh_colours_follow_a_single_active_taxel(tmp_path, hands, rrd):
    tactile = torch.zeros(2, 2, 351)
    tactile[1, 1, 42] = 1.0  # step 1, right hand, taxel 42
    path = log_rollout(tmp_path / "one.rrd", tactile=tactile, hands=hands)
    rows = rrd.component(path, f"/{rl.HANDS_MEASURED}/right", "Mesh3D:vertex_colors")
    cols = [np.array(r, dtype=np.uint32) for r in rows]  # rerun packs RGBA as 0xRRGGBBAA
    top = colormap_table("inferno")[255].astype(np.uint32)
    packed = (top[0] << 24) | (top[1] << 16) | (top[2] << 8) | 0xFF
    from ttp_rl.spaces.taxels import load_taxel_layout

    cell = (load_taxel_layout(side="right").vertex_to_taxel == 42).numpy()
    assert not (cols[0] == packed).any()
    np.testing.assert_array_equal(cols[1] == packed, cell)


def test_human_rollout_from_tensordict(tmp_path, hands, rrd):
    g = torch.Generator().manual_seed(1)
    state = torch.zeros(T, 200)
    state[:, slot("eef_position")] = torch.linspace(0, 0.2, T)[:, None]
    info = TensorDict({"success": torch.arange(T) > 5, "lift": torch.rand(T, generator=g)}, [T])
    td = TensorDict({
        keys.STATE_KEY: state,
        keys.TACTILE_KEY: torch.rand(T, 2, 351, generator=g),
        keys.IMAGE_KEY: torch.randint(0, 256, (T, 2, 3, 8, 8), dtype=torch.uint8, generator=g),
        keys.ACTION_SAMPLE_KEY: state[:, None].expand(T, K, 200).clone(),
        keys.EMBODIMENT_KEY: torch.full((T,), embodiment_id("human_mano")),
        ("next", keys.ENV_INFO_KEY): info,
        ("info", "contact_points"): torch.rand(T, 3, 3, generator=g),
        ("info", "contact_forces"): torch.rand(T, 3, 3, generator=g),
    }, [T])
    td[keys.INSTRUCTION_KEY] = NonTensorData("pick up the cup", batch_size=[T])
    path = log_rollout(tmp_path / "td.rrd", rollout=td, hands=hands,
                       contact_points_key=("info", "contact_points"),
                       contact_forces_key=("info", "contact_forces"))
    rrd.verify(path)
    steps = rrd.steps(path)
    every = set(range(T))
    for entity in ("/camera/view0", "/camera/view1", "/metrics/lift", "/metrics/success",
                   "/contacts", "/hands/measured/right", "/trajectory/predicted/right"):
        assert steps[entity] == every, entity
    # posed from the state: the measured right hand moves with eef_position
    pos = rrd.component(path, "/hands/measured/right", "Mesh3D:vertex_positions")
    first, last = np.array(pos[0]), np.array(pos[-1])
    np.testing.assert_allclose((last - first).mean(0), [0.2, 0.2, 0.2], atol=1e-4)


def test_log_predictions_of_a_validation_batch(tmp_path, hands, rrd):
    B = 3
    g = torch.Generator().manual_seed(2)
    batch = TensorDict({
        keys.STATE_KEY: torch.zeros(B, 200),
        keys.TACTILE_KEY: torch.rand(B, 2, 351, generator=g),
        keys.ACTION_CHUNK_KEY: torch.zeros(B, K, 200),
        keys.ACTION_SAMPLE_KEY: torch.randn(B, K, 200, generator=g) * 0.01,
        keys.TACTILE_SAMPLE_KEY: torch.rand(B, K, 2, 351, generator=g),
        keys.TACTILE_CHUNK_KEY: torch.rand(B, K, 2, 351, generator=g),
        keys.EMBODIMENT_KEY: torch.full((B,), embodiment_id("human_mano")),
    }, [B])
    path = log_predictions(tmp_path / "val.rrd", batch, step=500, max_samples=2, hands=hands)
    rrd.verify(path)
    steps = rrd.steps(path)
    for i in range(2):
        for entity in ("hands/measured/right", "hands/predicted/left", "tactile/predicted_chunk/right",
                       "tactile/target_chunk/left", "trajectory/predicted/right",
                       "trajectory/target/right", "action/predicted/right_theta"):
            assert steps[f"/val/sample{i}/{entity}"] == {500}, (i, entity)
    assert not any(e.startswith("/val/sample2/") for e in steps)


def test_bad_input_raises(tmp_path, hands):
    with pytest.raises(ValueError, match="disagree on the number of steps"):
        log_rollout(tmp_path / "a.rrd", tactile=torch.rand(3, 2, 351), state=torch.zeros(4, 200), hands=hands)
    with pytest.raises(ValueError, match=r"tactile\[right\].*must be in \[0, 1\].*1\.5"):
        bad = torch.zeros(1, 2, 351)
        bad[0, 1, 7] = 1.5
        log_rollout(tmp_path / "b.rrd", tactile=bad, hands=hands)
    with pytest.raises(ValueError, match="exactly one of path / spawn / connect_url"):
        rl.RerunLogger(path=tmp_path / "c.rrd", spawn=True, hands=hands)
    with pytest.raises(ValueError, match=r"pred_action: expected shape \[K, 200\]"):
        log_rollout(tmp_path / "d.rrd", pred_action=torch.zeros(2, 200), hands=hands)
    with pytest.raises(ValueError, match=r"camera 'x': a non-uint8 image must be float in \[0, 1\]"):
        log_rollout(tmp_path / "e.rrd", images={"x": torch.full((1, 4, 4, 3), 3.0)}, hands=hands)


def test_jpeg_images_and_fixed_pose_source(tmp_path, hands, rrd):
    img = torch.full((2, 32, 32, 3), 128, dtype=torch.uint8)
    path = log_rollout(tmp_path / "jpeg.rrd", images={"cam": img}, hands=hands, jpeg_quality=80)
    rrd.verify(path)
    assert len(rrd.component(path, "/camera/cam", "EncodedImage:blob")) == 2
    assert rrd.component(path, "/camera/cam", "Image:buffer") == []
    with pytest.raises(ValueError, match=r"jpeg_quality must be in \[1, 100\]"):
        rl.RerunLogger(path=tmp_path / "bad.rrd", hands=hands, jpeg_quality=0)
    # a hand drawn as the rest display cannot become a posed hand in the same recording
    with rl.RerunLogger(path=tmp_path / "mix.rrd", hands=hands) as rlog:
        rlog.log_step(0, tactile=torch.zeros(2, 351))
        with pytest.raises(ValueError, match="pose source"):
            rlog.log_step(1, tactile=torch.zeros(2, 351), state=torch.zeros(200), embodiment="human_mano")
