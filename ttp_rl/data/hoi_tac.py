"""HOI-Tac: tactile supervision from hand-object interaction sequences (paper Sec. "HOI-Tac").

The paper: "For each frame, we generate per-vertex binary contact labels on the 778-vertex MANO
hand mesh by thresholding the distance between the hand surface and object meshes. These
per-vertex contact signals are then projected onto the 351-taxel UniTacHand UV space". ttp_rl
does exactly that, with its own 351-taxel layout (:mod:`ttp_rl.spaces.taxels`):

1. pose the hand (any MANO-interface hand model, :mod:`ttp_rl.hand`) from its parameters;
2. per vertex, the signed distance to the nearest object surface (positive outside, negative
   inside) -- through trimesh proximity queries for arbitrary meshes
   (:func:`trimesh_signed_distance`, needs ``rtree``) or exactly and fast for analytic primitives
   (:class:`~ttp_rl.data.primitives.Primitive`);
3. contact = ``signed distance < threshold`` (penetration counts as contact);
4. taxel value = fraction of the taxel's vertex cell in contact
   (:func:`ttp_rl.spaces.tactile.vertices_to_taxels`).

This runs on any sequence given as MANO parameters plus object meshes and per-frame object poses,
so ARCTIC / DexYCB / OakInk-style data (MANO fits + object meshes + 6-DoF object tracks) can be
converted with :func:`hoi_tac_sequence`.

Examples:
    >>> import torch
    >>> from ttp_rl.data.primitives import Primitive
    >>> verts = torch.tensor([[[0.0, 0.0, 0.052], [0.0, 0.0, 0.2]]])  # [T=1, V=2, 3]
    >>> pose = torch.eye(4).expand(1, 1, 4, 4)  # [T, n_obj, 4, 4]
    >>> vertex_contacts(verts, [Primitive("sphere", (0.05,))], pose, threshold=0.005)
    tensor([[ True, False]])
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ttp_rl.data.primitives import Primitive, invert_pose, transform_points
from ttp_rl.keys import HAND_NAMES, NUM_HANDS, NUM_TAXELS

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "DEFAULT_CONTACT_THRESHOLD",
    "MANO_PARAM_SIZES",
    "trimesh_signed_distance",
    "object_signed_distance",
    "hand_object_signed_distance",
    "vertex_contacts",
    "hoi_tac_sequence",
    "load_sequence_npz",
    "main",
]

#: Contact threshold on the hand-to-object signed distance (m). 5 mm is a common choice for
#: distance-based contact labels on MANO fits, which carry a few mm of fitting noise.
DEFAULT_CONTACT_THRESHOLD: float = 0.005
#: MANO parameter name -> size, the hand model's forward() arguments.
MANO_PARAM_SIZES: dict[str, int] = {"betas": 10, "hand_pose": 45, "global_orient": 3, "transl": 3}

ObjectShape = Any  # a Primitive or a trimesh.Trimesh


def trimesh_signed_distance(mesh: trimesh.Trimesh, points: torch.Tensor) -> torch.Tensor:
    """Signed distance of ``points`` to a (watertight) trimesh, positive OUTSIDE.

    trimesh's own convention is positive inside; this flips it to match
    :meth:`Primitive.signed_distance`. Needs ``rtree``.

    Args:
        mesh: the object mesh, in the same frame as ``points``.
        points: float ``[N, 3]``.

    Returns:
        float ``[N]`` (dtype and device of ``points``).
    """
    import trimesh

    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"points must have shape [N, 3], got {list(points.shape)}")
    pts = points.detach().cpu().double().numpy()
    sd = trimesh.proximity.signed_distance(mesh, pts)  # [N], positive inside
    return torch.from_numpy(-np.asarray(sd)).to(dtype=points.dtype, device=points.device)


def object_signed_distance(shape: ObjectShape, points: torch.Tensor) -> torch.Tensor:
    """Signed distance to one object given in its own frame (primitive fast path or trimesh).

    Args:
        shape: a :class:`Primitive` or a ``trimesh.Trimesh``.
        points: float ``[*B, N, 3]`` in the object's frame.

    Returns:
        float ``[*B, N]``, positive outside.
    """
    if isinstance(shape, Primitive):
        return shape.signed_distance(points)
    if not hasattr(shape, "vertices") or not hasattr(shape, "faces"):
        raise TypeError(
            f"object shape must be a Primitive or a trimesh.Trimesh, got {type(shape).__name__}"
        )
    flat = points.reshape(-1, 3)  # [B*N, 3]
    return trimesh_signed_distance(shape, flat).reshape(points.shape[:-1])


def hand_object_signed_distance(
    vertices: torch.Tensor, objects: Sequence[ObjectShape], object_poses: torch.Tensor
) -> torch.Tensor:
    """Per-vertex signed distance to the nearest object, frame by frame.

    Args:
        vertices: float ``[T, V, 3]`` the posed hand mesh in the world frame.
        objects: ``n_obj`` shapes (:class:`Primitive` or ``trimesh.Trimesh``), each in its frame.
        object_poses: float ``[T, n_obj, 4, 4]`` world-from-object transforms.

    Returns:
        float ``[T, V]``: min over objects (``+inf`` where there is no object).
    """
    if vertices.ndim != 3 or vertices.shape[-1] != 3:
        raise ValueError(f"vertices must have shape [T, V, 3], got {list(vertices.shape)}")
    t = vertices.shape[0]
    if object_poses.shape != (t, len(objects), 4, 4):
        raise ValueError(
            f"object_poses must have shape [T={t}, n_obj={len(objects)}, 4, 4], "
            f"got {list(object_poses.shape)}"
        )
    out = torch.full(vertices.shape[:2], float("inf"), dtype=vertices.dtype, device=vertices.device)
    poses = object_poses.to(vertices.dtype)
    for k, shape in enumerate(objects):
        local = transform_points(invert_pose(poses[:, k]), vertices)  # [T, V, 3]
        out = torch.minimum(out, object_signed_distance(shape, local))
    return out


def vertex_contacts(
    vertices: torch.Tensor,
    objects: Sequence[ObjectShape],
    object_poses: torch.Tensor,
    *,
    threshold: float = DEFAULT_CONTACT_THRESHOLD,
) -> torch.Tensor:
    """Binary per-vertex contact labels: signed distance to any object below ``threshold``.

    Args:
        vertices: float ``[T, V, 3]`` (world frame).
        objects: shapes in their own frames.
        object_poses: float ``[T, n_obj, 4, 4]``.

    Keyword Args:
        threshold: metres; vertices closer than this (or inside an object) are in contact.

    Returns:
        bool ``[T, V]``.
    """
    if not threshold > 0:
        raise ValueError(f"contact threshold must be > 0 (metres), got {threshold!r}")
    return hand_object_signed_distance(vertices, objects, object_poses) < threshold


def _mano_tensor(params: Mapping[str, Any], name: str, side: str, t: int | None) -> torch.Tensor:
    if name not in params:
        raise KeyError(
            f"MANO parameters of the {side} hand lack {name!r}; expected keys "
            f"{list(MANO_PARAM_SIZES)}"
        )
    value = torch.as_tensor(params[name], dtype=torch.float32)
    size = MANO_PARAM_SIZES[name]
    if name == "betas" and value.ndim == 1:
        value = value.expand(t if t is not None else 1, size)  # one shape for the sequence
    if value.ndim != 2 or value.shape[1] != size or (t is not None and value.shape[0] != t):
        want = f"[{t if t is not None else 'T'}, {size}]"
        raise ValueError(
            f"MANO parameter {name!r} of the {side} hand: expected shape {want}, "
            f"got {list(value.shape)}"
        )
    if not bool(torch.isfinite(value).all()):
        frame = int((~torch.isfinite(value)).any(dim=1).nonzero()[0, 0])
        raise ValueError(f"MANO parameter {name!r} of the {side} hand is not finite at frame {frame}")
    return value


def hoi_tac_sequence(
    *,
    hand_models: Mapping[str, Any],
    mano: Mapping[str, Mapping[str, Any]],
    objects: Sequence[ObjectShape],
    object_poses: torch.Tensor,
    layouts: Mapping[str, Any],
    threshold: float = DEFAULT_CONTACT_THRESHOLD,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Convert one hand-object sequence to unified tactile readings.

    Keyword Args:
        hand_models: side (``"left"`` / ``"right"``) -> hand model with the MANO interface
            ``forward(betas=[T,10], hand_pose=[T,45], global_orient=[T,3], transl=[T,3])``
            returning ``(vertices [T,778,3], joints [T,21,3], ...)`` (e.g.
            ``ttp_rl.hand.make_hand_model(side)``, or a real MANO model).
        mano: side -> ``{"betas": [T,10] or [10], "hand_pose": [T,45], "global_orient": [T,3],
            "transl": [T,3]}`` in the objects' world frame. A side missing here is not tracked in
            the sequence: its tactile row is zeros with availability False.
        objects: the ``n_obj`` object shapes in their own frames (``Primitive`` or trimesh).
        object_poses: float ``[T, n_obj, 4, 4]`` world-from-object transforms per frame.
        layouts: side -> :class:`~ttp_rl.spaces.taxels.TaxelLayout` for each side in ``mano``.
        threshold: the contact distance threshold (m).

    Returns:
        ``(tactile, available)``: float ``[T, hands, 351]`` in [0, 1] (hands ordered as
        :data:`~ttp_rl.keys.HAND_NAMES`) and bool ``[T, hands]``.
    """
    from ttp_rl.spaces.tactile import vertices_to_taxels

    unknown = set(mano) - set(HAND_NAMES)
    if unknown:
        raise ValueError(f"unknown hand side(s) {sorted(unknown)!r}; expected {HAND_NAMES}")
    if not mano:
        raise ValueError("hoi_tac_sequence needs the MANO parameters of at least one hand")
    object_poses = torch.as_tensor(object_poses, dtype=torch.float32)
    t = object_poses.shape[0]
    tactile = torch.zeros(t, NUM_HANDS, NUM_TAXELS)
    available = torch.zeros(t, NUM_HANDS, dtype=torch.bool)
    for side, params in mano.items():
        for what, table in (("hand model", hand_models), ("taxel layout", layouts)):
            if side not in table:
                raise KeyError(f"no {what} given for the {side} hand (sides: {list(table)})")
        args = {name: _mano_tensor(params, name, side, t) for name in MANO_PARAM_SIZES}
        with torch.no_grad():
            vertices = hand_models[side](**args)[0]  # [T, 778, 3] (HandOutput.vertices)
        contact = vertex_contacts(vertices, objects, object_poses, threshold=threshold)  # [T, 778]
        h = HAND_NAMES.index(side)
        tactile[:, h] = vertices_to_taxels(contact.float(), layouts[side])
        available[:, h] = True
    return tactile, available


def load_sequence_npz(path: str | os.PathLike) -> tuple[dict[str, dict[str, np.ndarray]], np.ndarray]:
    """Read a hand-object sequence file (the command line's input format).

    The ``.npz`` holds, for each tracked side ``s`` in ``left`` / ``right``, the arrays
    ``s_betas`` (``[10]`` or ``[T, 10]``), ``s_hand_pose`` ``[T, 45]`` (axis-angle, MANO joint
    order), ``s_global_orient`` ``[T, 3]`` and ``s_transl`` ``[T, 3]``, plus ``object_poses``
    ``[T, n_obj, 4, 4]`` (world-from-object). Exporting ARCTIC / DexYCB / OakInk MANO fits and
    object tracks to this layout is a few lines of numpy per dataset.

    Returns:
        ``(mano, object_poses)``: side -> MANO parameter dict, and the pose array.
    """
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    if "object_poses" not in arrays:
        raise KeyError(f"{path}: missing array 'object_poses' [T, n_obj, 4, 4]")
    mano = {}
    for side in HAND_NAMES:
        names = {n: f"{side}_{n}" for n in MANO_PARAM_SIZES}
        present = [k for k in names.values() if k in arrays]
        if not present:
            continue
        missing = [k for k in names.values() if k not in arrays]
        if missing:
            raise KeyError(f"{path}: the {side} hand has {present} but lacks {missing}")
        mano[side] = {n: arrays[k] for n, k in names.items()}
    if not mano:
        raise KeyError(f"{path}: no hand arrays (expected e.g. 'right_hand_pose')")
    return mano, arrays["object_poses"]


def main(argv: list[str] | None = None) -> int:
    """``python -m ttp_rl.data.hoi_tac SEQ.npz --object MESH [--object MESH ...] --out OUT.npz``."""
    import argparse

    import trimesh

    from ttp_rl.hand import make_hand_model
    from ttp_rl.spaces.taxels import load_taxel_layout

    parser = argparse.ArgumentParser(description="HOI-Tac: MANO + object meshes -> tactile.")
    parser.add_argument("sequence", help=".npz sequence (see load_sequence_npz)")
    parser.add_argument("--object", action="append", required=True,
                        help="object mesh file (any format trimesh reads), in object_poses order")
    parser.add_argument("--out", required=True, help=".npz with tactile [T,2,351], available [T,2]")
    parser.add_argument("--mano-dir", default=None, help="folder with MANO_{RIGHT,LEFT}.pkl")
    parser.add_argument("--threshold", type=float, default=DEFAULT_CONTACT_THRESHOLD)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    mano, poses = load_sequence_npz(args.sequence)
    meshes = [trimesh.load(p, force="mesh") for p in args.object]
    tactile, available = hoi_tac_sequence(
        hand_models={s: make_hand_model(s, args.mano_dir) for s in mano}, mano=mano,
        objects=meshes, object_poses=torch.as_tensor(poses),
        layouts={s: load_taxel_layout(side=s) for s in mano}, threshold=args.threshold,
    )  # fmt: skip
    np.savez(args.out, tactile=tactile.numpy(), available=available.numpy())
    logging.getLogger(__name__).info("wrote %s: %d frames", args.out, tactile.shape[0])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
