"""InternData-Tac: sidecar format, world -> EEF -> MANO transform, projection, inactive arms."""

import numpy as np
import pytest
import torch

from ttp_rl.data.interndata_tac import (
    convert_episode,
    default_eef_from_mano,
    patches_to_mano_frame,
    read_sidecar,
    write_sidecar,
)
from ttp_rl.data.primitives import invert_pose, transform_points
from ttp_rl.hand import make_hand_model
from ttp_rl.hand.rotations import axis_angle_to_matrix
from ttp_rl.keys import HAND_NAMES
from ttp_rl.spaces.tactile import mesh_vertex_normals
from ttp_rl.spaces.taxels import load_taxel_layout

RIGHT, LEFT = HAND_NAMES.index("right"), HAND_NAMES.index("left")
T = 3


@pytest.fixture(scope="module")
def setup():
    models = {s: make_hand_model(s) for s in HAND_NAMES}
    layouts = {s: load_taxel_layout(side=s) for s in HAND_NAMES}
    gen = torch.Generator().manual_seed(3)
    eef = torch.eye(4).repeat(T, 1, 1)
    eef[:, :3, :3] = axis_angle_to_matrix(torch.randn(T, 3, generator=gen))
    eef[:, :3, 3] = torch.randn(T, 3, generator=gen) * 0.3
    return models, layouts, eef


def _mano_tip(model, slot: int) -> tuple[torch.Tensor, torch.Tensor]:
    with torch.no_grad():
        out = model(betas=torch.zeros(1, 10), hand_pose=torch.zeros(1, 45))
    normals = mesh_vertex_normals(out.vertices, model.faces)[0]
    v = int(model.tip_vertex_ids[slot])
    return out.vertices[0, v], normals[v]


def _world(points_m: torch.Tensor, eef: torch.Tensor, calib: torch.Tensor) -> torch.Tensor:
    """MANO-frame points [P, 3] -> world [T, P, 3] through T^W_U(t) T^U_M."""
    return transform_points(eef @ calib, points_m.expand(eef.shape[0], -1, 3))


def _regions(values: torch.Tensor, layout) -> set[str]:
    return {layout.region_names[int(layout.taxel_region[i])] for i in (values > 0).nonzero()[:, 0]}


def _peak_region(values: torch.Tensor, layout) -> str:
    return layout.region_names[int(layout.taxel_region[int(values.argmax())])]


def test_patch_on_index_tip_lands_on_index_tip(setup, tmp_path):
    models, layouts, eef = setup
    model = models["right"]
    calib = default_eef_from_mano(model)
    tip, normal = _mano_tip(model, 1)
    world = _world(tip[None], eef, calib)  # [T, 1, 3]
    world_n = (normal[None] @ (eef @ calib)[:, :3, :3].transpose(-1, -2))  # [T, 1, 3]
    # frame 0: a 2 N contact; frame 1: nothing; frame 2: a left-arm patch (inactive arm)
    path = write_sidecar(tmp_path / "episode_000000.parquet", {
        "frame": [0, 2], "arm": ["right", "left"],
        "position": torch.stack([world[0, 0], world[2, 0]]).numpy(),
        "normal": torch.stack([world_n[0, 0], world_n[2, 0]]).numpy(),
        "distance": [-0.0005, 0.0], "force": [2.0, 5.0],
    })  # fmt: skip
    patches = read_sidecar(path, num_frames=T)
    tactile, available = convert_episode(
        patches, num_frames=T, eef_poses={"right": eef}, active_arms=("right",),
        hand_models=models, layouts=layouts, calibration={"right": calib}, snap=False,
    )  # fmt: skip
    assert tactile.shape == (T, 2, 351)
    assert available[:, RIGHT].all() and not available[:, LEFT].any()
    # the 5 mm Gaussian kernel reaches the neighbouring distal segment, never another finger
    assert _peak_region(tactile[0, RIGHT], layouts["right"]) == "index_tip"
    assert _regions(tactile[0, RIGHT], layouts["right"]) <= {"index_tip", "index_distal"}
    assert bool((tactile[1:, RIGHT] == 0).all())  # no patch in frames 1, 2 of the right arm
    assert bool((tactile[:, LEFT] == 0).all())  # ignored, flagged unavailable
    # the same with snapping: the patch is already on the surface, so nothing changes
    snapped, _ = convert_episode(
        patches, num_frames=T, eef_poses={"right": eef}, active_arms=("right",),
        hand_models=models, layouts=layouts, calibration={"right": calib}, snap=True,
    )  # fmt: skip
    assert torch.allclose(snapped, tactile, atol=1e-5)


def test_pseudo_contact_decays_with_distance(setup, tmp_path):
    models, layouts, eef = setup
    model = models["left"]
    calib = default_eef_from_mano(model)
    tip, normal = _mano_tip(model, 0)  # thumb tip
    world = _world(tip[None], eef, calib)
    world_n = normal[None] @ (eef @ calib)[:, :3, :3].transpose(-1, -2)
    gaps = [0.001, 0.005, 0.02]  # the last is beyond near_distance (1 cm): no signal
    path = write_sidecar(tmp_path / "p.parquet", {
        "frame": [0, 1, 2], "arm": ["left"] * 3, "position": world[:, 0].numpy(),
        "normal": world_n[:, 0].numpy(), "distance": gaps, "force": [0.0, 0.0, 0.0],
    })  # fmt: skip
    tactile, available = convert_episode(
        read_sidecar(path, num_frames=T), num_frames=T, eef_poses={"left": eef},
        active_arms=("left",), hand_models=models, layouts=layouts,
    )  # fmt: skip
    peak = tactile[:, LEFT].amax(-1)
    assert 0 < float(peak[1]) < float(peak[0]) < 1.0 and float(peak[2]) == 0.0
    assert _peak_region(tactile[0, LEFT], layouts["left"]) == "thumb_tip"
    assert _regions(tactile[0, LEFT], layouts["left"]) <= {"thumb_tip", "thumb_distal"}
    assert available[:, LEFT].all() and not available[:, RIGHT].any()


def test_transform_roundtrip(setup):
    models, _, eef = setup
    calib = default_eef_from_mano(models["right"])
    pts = torch.randn(T, 5, 3)
    nrm = torch.nn.functional.normalize(torch.randn(T, 5, 3), dim=-1)
    world = transform_points(eef @ calib, pts)
    world_n = nrm @ (eef @ calib)[:, :3, :3].transpose(-1, -2)
    back, back_n = patches_to_mano_frame(world, world_n, eef, calib)
    assert torch.allclose(back, pts, atol=1e-5) and torch.allclose(back_n, nrm, atol=1e-5)
    # the calibration puts the palm centre at the EEF origin with the palm normal along +z
    assert torch.allclose(invert_pose(invert_pose(calib)), calib, atol=1e-6)


def _table(**over):
    base = {"frame": [0], "arm": ["right"], "position": np.zeros((1, 3)),
            "normal": np.array([[0.0, 0.0, 1.0]]), "distance": [0.0], "force": [1.0]}  # fmt: skip
    base.update(over)
    return base


@pytest.mark.parametrize(
    "over,match",
    [
        ({"frame": [5]}, "row 0 \\(frame 5\\) column 'frame'.*\\[0, 3\\)"),
        ({"arm": ["middle"]}, "column 'arm'.*'middle'"),
        ({"force": [-1.0]}, "column 'force'.*>= 0"),
        ({"normal": np.zeros((1, 3))}, "column 'normal'.*non-zero"),
        ({"distance": [float("nan")]}, "column 'distance'.*finite"),
    ],
)
def test_read_sidecar_rejects_bad_rows(tmp_path, over, match):
    path = write_sidecar(tmp_path / "bad.parquet", _table(**over))
    with pytest.raises(ValueError, match=match):
        read_sidecar(path, num_frames=T)


def test_read_sidecar_missing_column(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = tmp_path / "short.parquet"
    pq.write_table(pa.table({"frame": [0], "arm": ["right"]}), path)
    with pytest.raises(ValueError, match="lacks column.*position_x"):
        read_sidecar(path, num_frames=T)


def test_convert_episode_checks_inputs(setup, tmp_path):
    models, layouts, eef = setup
    patches = read_sidecar(write_sidecar(tmp_path / "ok.parquet", _table()), num_frames=T)
    with pytest.raises(KeyError, match="eef_poses.*'right'"):
        convert_episode(patches, num_frames=T, eef_poses={}, active_arms=("right",),
                        hand_models=models, layouts=layouts)  # fmt: skip
    with pytest.raises(ValueError, match="eef_poses\\['right'\\].*\\[T=3, 4, 4\\]"):
        convert_episode(patches, num_frames=T, eef_poses={"right": eef[:2]},
                        active_arms=("right",), hand_models=models, layouts=layouts)  # fmt: skip
    with pytest.raises(ValueError, match="unknown active arm"):
        convert_episode(patches, num_frames=T, eef_poses={"right": eef}, active_arms=("head",),
                        hand_models=models, layouts=layouts)  # fmt: skip
