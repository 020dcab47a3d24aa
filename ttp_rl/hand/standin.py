"""ttp_rl's redistributable stand-in hand: the MANO interface without MANO's data.

MANO files need a licence from their authors and cannot be shipped, so ttp_rl ships a
procedurally generated hand (:mod:`ttp_rl.hand.standin_mesh`, Apache-2.0, derived from no MANO
data) with exactly MANO's array shapes, joint order and kinematic tree. It is what tests and
default runs use; real MANO files plug in through :func:`ttp_rl.hand.load_mano_file`.

Arrays (see :class:`~ttp_rl.hand.params.HandParams`):

- ``weights``: per-vertex skinning along each finger's arc, blended smoothly (smoothstep,
  +-7 mm, +-9 mm at the thumb) across every joint; palm vertices near the knuckles blend
  between neighbouring fingers, those on the thenar partly follow the thumb's CMC joint.
- ``J_regressor``: each joint regressed from its ~20 nearest vertices (non-negative weights,
  rows sum to 1) so that ``J_regressor @ v_template`` is exactly the designed skeleton.
- ``shapedirs``: 10 smooth components (:data:`SHAPE_COMPONENTS`), each a per-bone affine
  deformation blended with the skinning weights (so it is continuous across joints); one
  unit of beta changes a size by about 5 %, and each component alone keeps the rest hand free
  of self-intersections up to +-3 (betas are meant to be ~N(0, 1), as MANO's).
- ``posedirs``: all zeros. MANO learns its pose correctives from scans; with no scans the
  stand-in has none (the LBS still computes the ``posedirs`` term).
- ``hands_components``: an orthonormal basis whose first rows are hand synergies
  (:data:`POSE_SYNERGIES`), completed by Gram-Schmidt; ``hands_mean``: a relaxed, slightly
  curled hand (flexion is a positive rotation about ``bone_axis x +y``).

The left hand is the mirror image (``x -> -x``) of the right one, as MANO's left hand is:
faces flip winding, and axis-angle poses map as ``(ax, ay, az) -> (ax, -ay, -az)``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch

from ttp_rl.hand.params import FINGER_JOINTS, MANO_PARENTS, HandParams
from ttp_rl.hand.standin_mesh import PARTS, build_standin_mesh, design_skeleton

__all__ = [
    "STANDIN_NAME",
    "STANDIN_VERSION",
    "SHAPE_COMPONENTS",
    "POSE_SYNERGIES",
    "standin_asset_path",
    "generate_standin_hand",
    "load_standin_hand",
    "mirror_hand_params",
    "write_standin_asset",
]

STANDIN_VERSION: int = 1
STANDIN_NAME: str = f"standin-v{STANDIN_VERSION}"
#: meaning of the stand-in's 10 shape coefficients (betas), in order.
SHAPE_COMPONENTS: tuple[str, ...] = (
    "scale", "palm_length", "palm_width", "palm_thickness", "finger_length",
    "finger_length_radial_gradient", "distal_length", "finger_spread", "thumb_length",
    "thumb_size",
)  # fmt: skip
#: the designed synergies that open ``hands_components`` (rows 0..4).
POSE_SYNERGIES: tuple[str, ...] = (
    "power_grasp", "thumb_opposition", "finger_spread", "index_pinch", "hook",
)  # fmt: skip
_Y = np.array([0.0, 1.0, 0.0])
_FINGERS = ("index", "middle", "ring", "little")


def standin_asset_path(version: int = STANDIN_VERSION) -> Path:
    """Path of the shipped right-hand asset (``.safetensors``; its ``.json`` sidecar beside it)."""
    return (
        Path(__file__).resolve().parent.parent
        / "assets"
        / "hand"
        / (f"standin_right_v{version}.safetensors")
    )


def _smoothstep(x: np.ndarray) -> np.ndarray:
    t = np.clip(0.5 * (x + 1.0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _chain_weights(s: np.ndarray, joint_arcs: tuple[float, ...], width: float) -> np.ndarray:
    """Weights ``[N, 4]`` on (parent, j1, j2, j3) for arc positions ``s`` ``[N]``."""
    steps = np.stack([_smoothstep((s - a) / width) for a in joint_arcs], -1)  # [N, 3]
    ones, zeros = np.ones_like(s)[:, None], np.zeros_like(s)[:, None]
    return np.concatenate([ones, steps], -1) - np.concatenate([steps, zeros], -1)


def _skinning_weights(mesh, skel) -> np.ndarray:
    V = mesh.vertices
    W = np.zeros((len(V), 16))
    palm = mesh.part < 0
    centers_z = np.array([skel.joints[FINGER_JOINTS[f][0]][2] for f in _FINGERS])
    order = np.argsort(centers_z)
    lateral = np.zeros((len(V), 4))  # hat functions over the fingers' z (palm vertices)
    for i, k in enumerate(order):
        e = np.zeros(4)
        e[i] = 1.0
        lateral[:, k] = np.interp(V[:, 2], centers_z[order], e)
    for k, finger in enumerate(_FINGERS):
        js = FINGER_JOINTS[finger]
        mcp, axis = skel.joints[js[0]], skel.axes[finger]
        arcs = tuple(float(np.linalg.norm(skel.joints[j] - mcp)) for j in js)
        s = (V - mcp) @ axis
        chain = _chain_weights(s, arcs, 0.007)  # [N, 4]
        own = mesh.part == PARTS.index(finger)
        lam = np.where(palm, lateral[:, k], own.astype(float))
        for c, j in enumerate((0, *js)):
            W[:, j] += lam * chain[:, c]
    js = FINGER_JOINTS["thumb"]
    cmc, axis = skel.joints[js[0]], skel.axes["thumb"]
    arcs = tuple(float(np.linalg.norm(skel.joints[j] - cmc)) for j in js)
    thumb = mesh.part == 0
    chain = _chain_weights((V[thumb] - cmc) @ axis, arcs, 0.009)
    W[thumb] = 0.0
    W[np.ix_(thumb, (0, *js))] = chain
    # thenar: palm vertices near the thumb metacarpal partly follow the CMC joint
    seg = skel.joints[14] - cmc
    t = np.clip((V - cmc) @ seg / (seg @ seg), 0.0, 1.0)
    dist = np.linalg.norm(V - (cmc + t[:, None] * seg), axis=1)
    w13 = np.where(palm, 0.75 * (1.0 - _smoothstep((dist - 0.019) / 0.009)), 0.0)
    W = W * (1.0 - w13[:, None])
    W[:, 13] += w13
    return W / W.sum(1, keepdims=True)


def _joint_regressor(V: np.ndarray, joints: np.ndarray, k: int = 20) -> np.ndarray:
    """Non-negative rows summing to 1 with ``R @ V == joints`` (active-set least change)."""
    R = np.zeros((len(joints), len(V)))
    for j, target in enumerate(joints):
        idx = np.argsort(np.linalg.norm(V - target, axis=1))[:k]
        while True:
            P = V[idx]
            d = np.linalg.norm(P - target, axis=1)
            w0 = np.exp(-((d / np.median(d)) ** 2))
            w0 /= w0.sum()
            A = np.concatenate([P.T, np.ones((1, len(idx)))])  # [4, k]
            lam = np.linalg.solve(A @ A.T, np.append(target, 1.0) - A @ w0)
            w = w0 + A.T @ lam
            if (w >= 0).all():
                break
            idx = idx[w >= 0]
            if len(idx) < 4:
                raise RuntimeError(f"cannot regress joint {j} from non-negative weights")
        R[j, idx] = w
    return R


# first joint of each joint's finger (0 for the wrist): the point a finger is attached at
_FINGER_ROOT: dict[int, int] = {j: js[0] for js in FINGER_JOINTS.values() for j in js} | {0: 0}


def _shape_dirs(V: np.ndarray, W: np.ndarray, skel) -> np.ndarray:
    """``[N, 3, 10]``: per component, per-joint affine maps ``M_j (v - J_j) + t_j`` blended by W."""
    J = skel.joints
    out = np.zeros((len(V), 3, len(SHAPE_COMPONENTS)))
    gradient = {"index": 1.0, "middle": 1 / 3, "ring": -1 / 3, "little": -1.0}

    def chain_stretch(M, t, finger, alpha, only_distal=False):
        js = FINGER_JOINTS[finger]
        a = skel.axes[finger]
        base = J[js[0]]
        for c, j in enumerate(js):
            if only_distal and c < 2:
                continue
            M[j] = alpha * np.outer(a, a)
            t[j] = 0.0 if only_distal else alpha * float(np.linalg.norm(J[j] - base)) * a

    for c, name in enumerate(SHAPE_COMPONENTS):
        M, t = np.zeros((16, 3, 3)), np.zeros((16, 3))
        if name == "scale":
            M[:] = 0.05 * np.eye(3)
            t[:] = 0.05 * (J - J[0])
        elif name in ("palm_length", "palm_width"):
            axis, alpha = (0, 0.06) if name == "palm_length" else (2, 0.06)
            M[0, axis, axis] = alpha
            t[1:, axis] = alpha * J[[_FINGER_ROOT[j] for j in range(1, 16)], axis]
        elif name == "palm_thickness":  # fingers keep their girth (else "scale" is spanned)
            M[0, 1, 1] = 0.12
            t[1:, 1] = 0.12 * J[[_FINGER_ROOT[j] for j in range(1, 16)], 1]
        elif name == "finger_length":
            for f in _FINGERS:
                chain_stretch(M, t, f, 0.07)
        elif name == "finger_length_radial_gradient":
            for f in _FINGERS:
                chain_stretch(M, t, f, 0.05 * gradient[f])
        elif name == "distal_length":
            for f in (*_FINGERS, "thumb"):
                chain_stretch(M, t, f, 0.10, only_distal=True)
        elif name == "finger_spread":
            for f in _FINGERS:
                theta = -0.05 * gradient[f]  # rotation about +y: negative moves towards +z
                K = theta * np.array([[0, 0, 1.0], [0, 0, 0], [-1.0, 0, 0]])  # theta [y]_x
                base = J[FINGER_JOINTS[f][0]]
                for j in FINGER_JOINTS[f]:
                    M[j], t[j] = K, K @ (J[j] - base)
        elif name == "thumb_length":
            chain_stretch(M, t, "thumb", 0.08)
        elif name == "thumb_size":
            base = J[FINGER_JOINTS["thumb"][0]]
            for j in FINGER_JOINTS["thumb"]:
                M[j], t[j] = 0.06 * np.eye(3), 0.06 * (J[j] - base)
        per_joint = np.einsum("jab,vjb->vja", M, V[:, None, :] - J[None]) + t[None]  # [N,16,3]
        out[:, :, c] = np.einsum("vj,vja->va", W, per_joint)
    return out


def _pose_basis(skel) -> tuple[np.ndarray, np.ndarray]:
    """(hands_components [45, 45] orthonormal rows, hands_mean [45])."""
    flex = {f: np.cross(skel.axes[f], _Y) for f in _FINGERS}
    flex = {f: a / np.linalg.norm(a) for f, a in flex.items()}
    at = skel.axes["thumb"]
    bend = np.array([0.0, 0.3, -1.0])
    bend = bend - bend.dot(at) * at
    flex["thumb"] = np.cross(at, bend / np.linalg.norm(bend))
    abduct_thumb = np.cross(flex["thumb"], at)

    def pose(per_joint: dict[int, np.ndarray]) -> np.ndarray:
        p = np.zeros((15, 3))
        for j, aa in per_joint.items():
            p[j - 1] = aa
        return p.ravel()

    def curl(f, amounts):
        return {j: a * flex[f] for j, a in zip(FINGER_JOINTS[f], amounts)}

    spread = {"index": -1.0, "middle": -0.3, "ring": 0.3, "little": 1.0}
    syn = [
        pose(
            {k: v for f in _FINGERS for k, v in curl(f, (1.0, 1.0, 0.7)).items()}
            | curl("thumb", (0.3, 0.5, 0.5))
        ),
        pose({13: 0.8 * abduct_thumb + 0.3 * flex["thumb"], 14: 0.4 * flex["thumb"]}),
        pose({FINGER_JOINTS[f][0]: spread[f] * _Y for f in _FINGERS}),
        pose(curl("index", (0.8, 1.0, 0.6)) | curl("thumb", (0.3, 0.6, 0.6))),
        pose({k: v for f in _FINGERS for k, v in curl(f, (-0.5, 1.0, 1.0)).items()}),
    ]
    basis: list[np.ndarray] = []
    for v in [*syn, *np.eye(45)]:
        for b in basis:
            v = v - v.dot(b) * b
        n = np.linalg.norm(v)
        if n > 1e-6 and len(basis) < 45:
            basis.append(v / n)
    mean = pose(
        {
            k: v
            for f, scale in zip(_FINGERS, (0.8, 0.9, 1.0, 1.15))
            for k, v in curl(f, (0.15 * scale, 0.30 * scale, 0.20 * scale)).items()
        }
        | curl("thumb", (0.10, 0.15, 0.15))
        | {13: 0.2 * abduct_thumb + 0.1 * flex["thumb"]}
    )
    return np.stack(basis), mean


def generate_standin_hand() -> HandParams:
    """Build the stand-in right hand from scratch (deterministic; what the shipped asset holds)."""
    skel = design_skeleton()
    mesh = build_standin_mesh(skel)
    W = _skinning_weights(mesh, skel)
    components, mean = _pose_basis(skel)

    def f32(a):
        return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)

    return HandParams(
        v_template=f32(mesh.vertices),
        faces=torch.as_tensor(mesh.faces, dtype=torch.long),
        shapedirs=f32(_shape_dirs(mesh.vertices, W, skel)),
        posedirs=torch.zeros(778, 3, 135),
        J_regressor=f32(_joint_regressor(mesh.vertices, skel.joints)),
        weights=f32(W),
        parents=torch.tensor(MANO_PARENTS, dtype=torch.long),
        hands_components=f32(components),
        hands_mean=f32(mean),
        tip_vertex_ids=torch.as_tensor(mesh.tip_ids, dtype=torch.long),
        side="right",
        name=STANDIN_NAME,
    ).validate()


def mirror_hand_params(params: HandParams) -> HandParams:
    """The mirror image (``x -> -x``) of a hand: right <-> left, as MANO's left hand mirrors its
    right one. Poses map as ``(ax, ay, az) -> (ax, -ay, -az)`` per joint."""
    m = torch.tensor([-1.0, 1.0, 1.0])
    pose_sign = torch.tensor([1.0, -1.0, -1.0]).repeat(15)  # [45]
    # posedirs column (joint, a, b) holds (R - I)[a, b], which picks up the sign m_a * m_b
    ab_sign = (m[:, None] * m[None, :]).flatten().repeat(15)  # [135]
    return HandParams(
        v_template=params.v_template * m,
        faces=params.faces[:, [0, 2, 1]].contiguous(),
        shapedirs=params.shapedirs * m[None, :, None],
        posedirs=params.posedirs * m[None, :, None] * ab_sign,
        J_regressor=params.J_regressor.clone(),
        weights=params.weights.clone(),
        parents=params.parents.clone(),
        hands_components=params.hands_components * pose_sign,
        hands_mean=params.hands_mean * pose_sign,
        tip_vertex_ids=params.tip_vertex_ids.clone(),
        side="left" if params.side == "right" else "right",
        name=params.name,
    ).validate()


def load_standin_hand(side: str = "right") -> HandParams:
    """The shipped stand-in hand; ``side="left"`` is the mirrored right hand.

    >>> load_standin_hand("left").v_template.shape
    torch.Size([778, 3])
    """
    if side not in ("right", "left"):
        raise ValueError(f"load_standin_hand: side must be 'right' or 'left', got {side!r}")
    from safetensors.torch import load_file

    path = standin_asset_path()
    if not path.is_file():
        raise FileNotFoundError(
            f"stand-in hand asset {str(path)!r} is missing; regenerate it with "
            "`python scripts/make_standin_hand.py`"
        )
    t = load_file(str(path))
    if "posedirs" not in t:  # stored only when non-zero (v1 has no pose correctives)
        t["posedirs"] = torch.zeros(778, 3, 135)
    params = HandParams(**t, side="right", name=STANDIN_NAME).validate()
    return params if side == "right" else mirror_hand_params(params)


def write_standin_asset(directory: str | Path | None = None) -> tuple[Path, Path]:
    """Generate the right stand-in and write ``standin_right_v1.safetensors`` + ``.json``.

    Returns:
        The paths of the tensor file and of its metadata sidecar.
    """
    from safetensors.torch import save_file

    params = generate_standin_hand()
    default = standin_asset_path()
    out = Path(directory) if directory is not None else default.parent
    out.mkdir(parents=True, exist_ok=True)
    path = out / default.name
    meta = {"name": STANDIN_NAME, "side": "right", "version": str(STANDIN_VERSION)}
    tensors = {k: v.contiguous() for k, v in params.tensors().items()}
    if not bool(tensors["posedirs"].any()):
        del tensors["posedirs"]  # all zeros: the loader restores them (saves 1.2 MB)
    save_file(tensors, str(path), metadata=meta)
    path.chmod(0o644)
    sidecar = {
        **meta,
        "version": STANDIN_VERSION,
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "generator": "scripts/make_standin_hand.py (ttp_rl.hand.standin.generate_standin_hand)",
        "license": "Apache-2.0; procedurally generated, derived from no MANO data",
        "units": "metres",
        "axes": "+x wrist->fingers, +y out of the palm (palmar), +z towards the thumb",
        "counts": {"vertices": 778, "faces": 1538, "joints": 16, "wrist_boundary_vertices": 16},
        "shape_components": list(SHAPE_COMPONENTS),
        "pose_synergies": list(POSE_SYNERGIES),
        "posedirs": "zeros (no pose correctives); not stored, restored by the loader",
        "left_hand": "mirror x -> -x of this file (ttp_rl.hand.standin.mirror_hand_params)",
    }
    json_path = path.with_suffix(".json")
    json_path.write_text(json.dumps(sidecar, indent=2) + "\n")
    return path, json_path
