"""HOI-Tac: distance-thresholded vertex contacts on the hand model, projected to the taxels."""

import pytest
import torch

from ttp_rl.data.hoi_tac import hoi_tac_sequence, vertex_contacts
from ttp_rl.data.primitives import Primitive
from ttp_rl.hand import make_hand_model
from ttp_rl.keys import HAND_NAMES
from ttp_rl.spaces.tactile import mesh_vertex_normals
from ttp_rl.spaces.taxels import load_taxel_layout

RIGHT = HAND_NAMES.index("right")
LEFT = HAND_NAMES.index("left")


@pytest.fixture(scope="module")
def hand():
    model = make_hand_model("right")
    layout = load_taxel_layout(side="right")
    return model, layout


def _mano(t: int) -> dict[str, torch.Tensor]:
    return {
        "betas": torch.zeros(10),
        "hand_pose": torch.zeros(t, 45),
        "global_orient": torch.zeros(t, 3),
        "transl": torch.zeros(t, 3),
    }


def _posed(model):
    with torch.no_grad():
        out = model(betas=torch.zeros(1, 10), hand_pose=torch.zeros(1, 45))
    verts = out.vertices[0]
    normals = mesh_vertex_normals(out.vertices, model.faces)[0]
    return verts, normals


def _sphere_at_vertex(model, vertex: int, radius: float, gap: float) -> torch.Tensor:
    """Pose ``[1, 1, 4, 4]`` of a sphere touching ``vertex`` from outside at ``gap``."""
    verts, normals = _posed(model)
    pose = torch.eye(4)
    pose[:3, 3] = verts[vertex] + normals[vertex] * (radius + gap)
    return pose[None, None]


def _lit_regions(tactile: torch.Tensor, layout) -> set[str]:
    lit = (tactile > 0).nonzero().squeeze(-1)
    return {layout.region_names[int(layout.taxel_region[i])] for i in lit}


@pytest.mark.parametrize("finger,tip_slot", [("index", 1), ("thumb", 0), ("little", 4)])
def test_sphere_on_fingertip_lights_that_tip_only(hand, finger, tip_slot):
    model, layout = hand
    tip = int(model.tip_vertex_ids[tip_slot])
    sphere = Primitive("sphere", (0.008,))
    pose = _sphere_at_vertex(model, tip, 0.008, 0.001)
    tactile, available = hoi_tac_sequence(
        hand_models={"right": model}, mano={"right": _mano(1)}, objects=[sphere],
        object_poses=pose, layouts={"right": layout},
    )  # fmt: skip
    assert tactile.shape == (1, 2, 351) and available.tolist() == [[False, True]]
    regions = _lit_regions(tactile[0, RIGHT], layout)
    assert regions == {f"{finger}_tip"}, regions
    assert float(tactile[0, RIGHT].max()) == 1.0  # the taxel at the pole is fully in contact
    assert bool((tactile[0, LEFT] == 0).all())


def test_palm_contact_lights_palm(hand):
    model, layout = hand
    verts, normals = _posed(model)
    palm_taxels = [i for i, n in enumerate(layout.region_names) if n.startswith("palm")]
    covered = layout.vertex_to_taxel >= 0
    in_palm = covered & torch.isin(
        layout.taxel_region[layout.vertex_to_taxel.clamp_min(0)], torch.tensor(palm_taxels)
    )
    # the palm vertex closest to the palm's centroid
    centre = verts[in_palm].mean(0)
    idx = torch.nonzero(in_palm).squeeze(-1)
    vertex = int(idx[(verts[idx] - centre).norm(dim=-1).argmin()])
    ball = Primitive("sphere", (0.01,))
    tactile, _ = hoi_tac_sequence(
        hand_models={"right": model}, mano={"right": _mano(1)}, objects=[ball],
        object_poses=_sphere_at_vertex(model, vertex, 0.01, 0.001), layouts={"right": layout},
    )  # fmt: skip
    regions = _lit_regions(tactile[0, RIGHT], layout)
    assert regions and all(r.startswith("palm") for r in regions), regions


def test_trimesh_path_agrees_with_analytic_path(hand):
    model, layout = hand
    gen = torch.Generator().manual_seed(0)
    t = 2
    mano = _mano(t)
    mano["hand_pose"] = 0.3 * torch.randn(t, 45, generator=gen)
    with torch.no_grad():
        verts = model(betas=torch.zeros(t, 10), hand_pose=mano["hand_pose"]).vertices
    shapes = [Primitive("cylinder", (0.02, 0.03)), Primitive("sphere", (0.02,))]
    poses = torch.eye(4).repeat(t, 2, 1, 1)
    poses[:, 0, :3, 3] = verts[:, 300] + torch.tensor([0.0, 0.0, 0.01])
    poses[:, 1, :3, 3] = verts[:, int(model.tip_vertex_ids[2])] + torch.tensor([0.0, 0.015, 0.0])
    analytic = vertex_contacts(verts, shapes, poses, threshold=0.005)
    meshes = [s.to_trimesh(resolution=96) for s in shapes]
    general = vertex_contacts(verts, meshes, poses, threshold=0.005)
    assert analytic.any()
    mismatch = (analytic != general).float().mean()
    assert float(mismatch) < 0.005, float(mismatch)
    ta, _ = hoi_tac_sequence(hand_models={"right": model}, mano={"right": mano}, objects=shapes,
                             object_poses=poses, layouts={"right": layout})  # fmt: skip
    tg, _ = hoi_tac_sequence(hand_models={"right": model}, mano={"right": mano}, objects=meshes,
                             object_poses=poses, layouts={"right": layout})  # fmt: skip
    assert float((ta - tg).abs().max()) < 0.35  # a taxel differs by at most one boundary vertex


def test_threshold_is_monotonic_and_far_objects_give_nothing(hand):
    model, layout = hand
    tip = int(model.tip_vertex_ids[1])
    pose = _sphere_at_vertex(model, tip, 0.01, 0.004)
    verts, _ = _posed(model)
    sphere = [Primitive("sphere", (0.01,))]
    small = vertex_contacts(verts[None], sphere, pose, threshold=0.003)
    large = vertex_contacts(verts[None], sphere, pose, threshold=0.006)
    assert not small.any() and large.any()
    far = pose.clone()
    far[..., 2, 3] += 1.0
    tactile, available = hoi_tac_sequence(
        hand_models={"right": model}, mano={"right": _mano(1)}, objects=sphere,
        object_poses=far, layouts={"right": layout},
    )  # fmt: skip
    assert bool((tactile == 0).all()) and available.tolist() == [[False, True]]


def test_bad_inputs_raise(hand):
    model, layout = hand
    pose = torch.eye(4)[None, None]
    sphere = [Primitive("sphere", (0.01,))]
    kwargs = dict(hand_models={"right": model}, objects=sphere, object_poses=pose,
                  layouts={"right": layout})  # fmt: skip
    mano = _mano(1)
    del mano["transl"]
    with pytest.raises(KeyError, match="'transl'"):
        hoi_tac_sequence(mano={"right": mano}, **kwargs)
    mano = _mano(1)
    mano["hand_pose"] = torch.zeros(2, 45)
    with pytest.raises(ValueError, match="hand_pose.*\\[1, 45\\]"):
        hoi_tac_sequence(mano={"right": mano}, **kwargs)
    mano = _mano(1)
    mano["global_orient"] = torch.full((1, 3), float("nan"))
    with pytest.raises(ValueError, match="not finite at frame 0"):
        hoi_tac_sequence(mano={"right": mano}, **kwargs)
    with pytest.raises(ValueError, match="'middle'"):
        hoi_tac_sequence(mano={"middle": _mano(1)}, **kwargs)
    with pytest.raises(KeyError, match="left hand"):
        hoi_tac_sequence(mano={"left": _mano(1)}, **kwargs)
    with pytest.raises(ValueError, match="threshold"):
        vertex_contacts(torch.zeros(1, 5, 3), sphere, pose, threshold=0.0)
    with pytest.raises(ValueError, match="object_poses"):
        vertex_contacts(torch.zeros(2, 5, 3), sphere, pose)


def test_command_line_on_a_sequence_file(hand, tmp_path):
    import numpy as np

    from ttp_rl.data.hoi_tac import load_sequence_npz, main

    model, _ = hand
    pose = _sphere_at_vertex(model, int(model.tip_vertex_ids[1]), 0.008, 0.001)
    mesh = tmp_path / "ball.ply"
    Primitive("sphere", (0.008,)).to_trimesh().export(mesh)
    t = 2
    poses = pose.expand(t, 1, 4, 4).clone()
    poses[1, 0, 2, 3] += 0.5  # frame 1: the ball is far away
    seq = tmp_path / "seq.npz"
    np.savez(seq, right_betas=np.zeros(10), right_hand_pose=np.zeros((t, 45)),
             right_global_orient=np.zeros((t, 3)), right_transl=np.zeros((t, 3)),
             object_poses=poses.numpy())  # fmt: skip
    out = tmp_path / "tactile.npz"
    assert main([str(seq), "--object", str(mesh), "--out", str(out)]) == 0
    with np.load(out) as res:
        tactile, available = res["tactile"], res["available"]
    assert tactile.shape == (t, 2, 351) and available.tolist() == [[False, True]] * t
    assert tactile[0, RIGHT].max() > 0 and tactile[1].max() == 0
    bad = tmp_path / "bad.npz"
    np.savez(bad, right_hand_pose=np.zeros((t, 45)), object_poses=poses.numpy())
    with pytest.raises(KeyError, match="lacks.*right_betas"):
        load_sequence_npz(bad)
