import hashlib
import json

import numpy as np
import pytest
import torch
import trimesh

from ttp_rl.hand import HandModel, load_standin_hand, mirror_hand_params
from ttp_rl.hand.params import FINGER_JOINTS
from ttp_rl.hand.standin import (
    SHAPE_COMPONENTS,
    generate_standin_hand,
    standin_asset_path,
)
from ttp_rl.hand.standin_mesh import build_standin_mesh, design_skeleton


def _edge_counts(faces):
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    return np.unique(e, axis=0, return_counts=True)


def _capped(V, F):
    """Close the wrist with a fan around the boundary loop's centroid (reversed boundary)."""
    directed = {tuple(e) for e in np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])}
    edges, counts = _edge_counts(F)
    c = len(V)
    cap = []
    for a, b in edges[counts == 1]:
        cap.append((b, a, c) if (a, b) in directed else (a, b, c))
    loop = np.unique(edges[counts == 1])
    return trimesh.Trimesh(np.vstack([V, V[loop].mean(0)]), np.vstack([F, cap]), process=False)


def _segment_triangle_hits(V, F, chunk=512):
    """Mesh edges crossing a face they do not touch (Moller-Trumbore), as (edge, face) pairs."""
    E, _ = _edge_counts(F)
    tri = V[F]  # [F, 3, 3]
    lo_f, hi_f = tri.min(1), tri.max(1)
    seg = V[E]  # [E, 2, 3]
    lo_e, hi_e = seg.min(1), seg.max(1)
    pairs = []
    for s in range(0, len(E), chunk):  # bounding-box overlap first
        sl = slice(s, s + chunk)
        ov = ((lo_e[sl, None] <= hi_f[None]) & (hi_e[sl, None] >= lo_f[None])).all(-1)
        i, j = np.nonzero(ov)
        pairs.append(np.stack([i + s, j], 1))
    i, j = np.concatenate(pairs).T
    keep = ~(E[i, :, None] == F[j, None, :]).any((1, 2))  # skip faces the edge touches
    i, j = i[keep], j[keep]
    p0, d = V[E[i, 0]], V[E[i, 1]] - V[E[i, 0]]
    v0, e1, e2 = tri[j, 0], tri[j, 1] - tri[j, 0], tri[j, 2] - tri[j, 0]
    h = np.cross(d, e2)
    a = (e1 * h).sum(-1)
    ok = np.abs(a) > 1e-15
    inv = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
    sv = p0 - v0
    u = inv * (sv * h).sum(-1)
    q = np.cross(sv, e1)
    v = inv * (d * q).sum(-1)
    t = inv * (e2 * q).sum(-1)
    eps = 1e-9
    hit = ok & (u > eps) & (v > eps) & (u + v < 1 - eps) & (t > eps) & (t < 1 - eps)
    return list(zip(i[hit].tolist(), j[hit].tolist()))


def test_shipped_asset_matches_the_generator(right_params):
    fresh = generate_standin_hand()
    for name, t in fresh.tensors().items():
        shipped = getattr(right_params, name)
        if t.is_floating_point():
            torch.testing.assert_close(shipped, t, atol=1e-6, rtol=0, msg=name)
        else:
            assert torch.equal(shipped, t), name
    meta = json.loads(standin_asset_path().with_suffix(".json").read_text())
    assert meta["sha256"] == hashlib.sha256(standin_asset_path().read_bytes()).hexdigest()
    assert meta["name"] == right_params.name == "standin-v1" and meta["version"] == 1


def test_mesh_is_a_disc_open_only_at_the_wrist(right_params):
    V, F = right_params.v_template.double().numpy(), right_params.faces.numpy()
    assert V.shape == (778, 3) and F.shape == (1538, 3)
    edges, counts = _edge_counts(F)
    assert set(counts.tolist()) == {1, 2}  # manifold: every edge in one or two faces
    boundary = edges[counts == 1]
    loop = np.unique(boundary)
    assert len(boundary) == len(loop) == 16  # one loop (every boundary vertex has degree 2)
    assert (np.bincount(boundary.ravel(), minlength=778)[loop] == 2).all()
    # the 16 boundary edges form ONE cycle
    nxt = {}
    for a, b in boundary:
        nxt.setdefault(a, []).append(b)
        nxt.setdefault(b, []).append(a)
    seen, prev, cur = {loop[0]}, None, loop[0]
    while True:
        step = [n for n in nxt[cur] if n != prev][0]
        if step == loop[0]:
            break
        prev, cur = cur, step
        seen.add(cur)
    assert len(seen) == 16
    assert V[loop, 0].max() < 0.0  # the opening is the wrist (x < 0, the fingers point +x)
    mesh = trimesh.Trimesh(V, F, process=False)
    assert mesh.is_winding_consistent
    capped = _capped(V, F)
    assert capped.is_watertight and capped.euler_number == 2
    assert capped.volume > 1.5e-4  # outward normals; ~225 cm^3 like an adult hand


def test_no_self_intersections_at_rest(right_params):
    V, F = right_params.v_template.double().numpy(), right_params.faces.numpy()
    assert _segment_triangle_hits(V, F) == []


def test_self_intersection_check_detects_a_crossing(right_params):
    V = right_params.v_template.double().numpy().copy()
    F = right_params.faces.numpy()
    tip = int(right_params.tip_vertex_ids[1])  # push the index tip through the middle finger
    V[tip] = V[int(right_params.tip_vertex_ids[2])] - [0.01, 0.0, 0.0]
    assert len(_segment_triangle_hits(V, F)) > 0


def test_skeleton_regression_and_proportions(right_params):
    skel = design_skeleton()
    J = right_params.J_regressor.double() @ right_params.v_template.double()
    torch.testing.assert_close(J, torch.from_numpy(skel.joints), atol=1e-6, rtol=0)
    R = right_params.J_regressor
    assert (R >= 0).all() and torch.allclose(R.sum(1), torch.ones(16), atol=1e-6)
    J = J.float()
    palm_length = (J[4] - J[0]).norm()
    assert 0.08 < palm_length < 0.10
    palm_width = (J[1] - J[7]).norm() + 2 * 0.009
    assert 0.065 < palm_width < 0.09
    hand_length = (right_params.v_template[right_params.tip_vertex_ids[2]] - J[0]).norm()
    assert 0.17 < hand_length < 0.20
    for finger, (a, b, c) in FINGER_JOINTS.items():
        assert (J[b] - J[a]).norm() > (J[c] - J[b]).norm() > 0.015, finger
    thumb_dir = J[15] - J[13]
    assert thumb_dir[1] > 0.3 * thumb_dir.norm() and thumb_dir[2] > 0  # opposed, radial


def test_skinning_weights(right_params):
    W = right_params.weights
    assert torch.allclose(W.sum(1), torch.ones(778), atol=1e-6) and (W >= 0).all()
    dominant = torch.bincount(W.argmax(1), minlength=16)
    assert (dominant > 0).all()
    assert ((W > 0.05) & (W < 0.95)).any(1).sum() > 100  # smooth blending near joints


def test_shape_and_pose_bases(right_params, flat_model):
    sd = right_params.shapedirs.flatten(0, 1)  # [2334, 10]
    assert torch.linalg.matrix_rank(sd) == len(SHAPE_COMPONENTS) == 10
    assert (right_params.posedirs == 0).all()
    C = right_params.hands_components
    torch.testing.assert_close(C @ C.T, torch.eye(45), atol=1e-5, rtol=0)
    # beta[0] is overall scale: +1 makes the hand ~5 % longer
    betas = torch.zeros(1, 10)
    betas[0, 0] = 1.0
    out = flat_model(betas, torch.zeros(1, 45))
    length = (out.joints[0, 18] - out.joints[0, 0]).norm()
    rest = (right_params.v_template[right_params.tip_vertex_ids[2]]).norm()
    assert length / rest == pytest.approx(1.05, abs=0.01)
    # the mean pose flexes every finger joint towards the palm (+y for the fingertips)
    mean = HandModel(right_params)(torch.zeros(1, 10), torch.zeros(1, 45))
    assert (
        mean.joints[0, 17:, 1] > right_params.v_template[right_params.tip_vertex_ids[1:], 1]
    ).all()


def test_left_hand_is_the_mirror(right_params, left_params):
    assert left_params.side == "left"
    torch.testing.assert_close(
        left_params.v_template, right_params.v_template * torch.tensor([-1.0, 1, 1])
    )
    assert torch.equal(left_params.faces, right_params.faces[:, [0, 2, 1]])
    capped = _capped(left_params.v_template.double().numpy(), left_params.faces.numpy())
    assert capped.is_watertight and capped.volume > 1.5e-4  # still outward oriented
    back = mirror_hand_params(left_params)
    for name, t in back.tensors().items():
        assert torch.equal(t, getattr(right_params, name)), name


def _posed_hits(model, faces, betas):
    V = model(betas[None], torch.zeros(1, 45)).vertices[0].double().numpy()
    return _segment_triangle_hits(V, faces)


def test_typical_shapes_stay_free_of_self_intersections(right_params, flat_model):
    g = torch.Generator().manual_seed(7)
    for _ in range(3):
        assert (
            _posed_hits(flat_model, right_params.faces.numpy(), torch.randn(10, generator=g)) == []
        )


@pytest.mark.slow
@pytest.mark.parametrize("value", [-3.0, 3.0])
def test_each_shape_component_at_3_sigma_is_free_of_self_intersections(
    right_params, flat_model, value
):
    for c, name in enumerate(SHAPE_COMPONENTS):
        betas = torch.zeros(10)
        betas[c] = value
        assert _posed_hits(flat_model, right_params.faces.numpy(), betas) == [], name


def test_generator_is_deterministic():
    a, b = build_standin_mesh(), build_standin_mesh()
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def test_bad_side_raises():
    with pytest.raises(ValueError, match=r"side must be 'right' or 'left', got 'both'"):
        load_standin_hand("both")


def test_faces_do_not_depend_on_the_cpus_rounding(monkeypatch):
    """The band triangulation decides ties between equal angles the same way whatever the last
    bits of arctan2 are (they differ between CPU kinds: AVX2-only machines built other faces)."""
    reference = build_standin_mesh().faces
    rng = np.random.default_rng(0)
    exact = np.arctan2

    def jittered(y, x, *args, **kwargs):  # +-4 ulp, as another CPU's SIMD kernel might round
        out = exact(y, x, *args, **kwargs)
        return out + np.spacing(out) * rng.integers(-4, 5, size=np.shape(out))

    monkeypatch.setattr(np, "arctan2", jittered)
    for _ in range(3):
        assert np.array_equal(build_standin_mesh().faces, reference)
