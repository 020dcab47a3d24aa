"""Build ttp_rl's taxel layout from any MANO-interface hand (deterministic).

:func:`build_taxel_layout` turns a :class:`~ttp_rl.hand.params.HandParams` (the stand-in hand or
a user's MANO file) into a :class:`~ttp_rl.spaces.taxels.TaxelLayout` following the v1 design
(see :mod:`ttp_rl.spaces.taxels`):

1. Rest mesh: ``v_template`` (the flat hand), rest joints ``J_regressor @ v_template``, vertex
   normals and barycentric areas, all in float64.
2. Hand frame from the rest joints: ``u`` = wrist -> mean of the four finger MCP joints,
   ``across`` = index MCP -> little MCP (radial -> ulnar) made orthogonal to ``u``, and the volar
   direction ``cross(u, across)`` for a right hand (negated for a left hand, its mirror image).
3. Regions from :func:`ttp_rl.hand.regions.vertex_regions` (with ``tip_fraction =
   TIP_FRACTION``, so the tip cap is the last 30 % of the distal-joint -> tip axis): a finger
   segment keeps its name; ``palm``
   vertices are split into the palm sub-regions by their palm uv (:data:`REGION_RECTS`).
4. Coverage: a finger segment's vertex is covered when its normal is within
   ``arccos(SEGMENT_COVER_COS)`` of the segment's volar direction (the volar face and the sides);
   a palm vertex when within ``arccos(PALM_COVER_COS)`` of the volar direction and not on the
   mesh boundary (the open wrist rim); tip caps all round.
5. uv: ``u`` = projection on the segment axis (MCP -> PIP, PIP -> DIP, DIP -> tip vertex, the tip
   cap on the DIP -> tip axis too), ``v`` = projection on the ulnar direction, each min-max
   normalised over the region's covered vertices.
6. Taxels: a region with ``n = REGION_BUDGET[region]`` taxels has fixed canonical uv positions
   (:func:`canonical_uv`, ordered by ``u`` then ``v``), so taxel ``i`` means the same region and
   (u, v) on every hand. Each is anchored at a distinct covered vertex of the region by an
   optimal assignment in uv (minimal total squared uv distance); each covered vertex then joins
   the cell of its nearest anchor (3D distance on the rest mesh). ``taxel_uv`` stores the
   canonical uv, ``rest_position`` / ``rest_normal`` the anchor vertex's.

Everything is mirror-symmetric, so the left hand gives the same indices and uv as the right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ttp_rl.hand.params import HandParams
from ttp_rl.hand.regions import vertex_regions
from ttp_rl.spaces.taxels import (
    FINGERS,
    NUM_MANO_VERTICES,
    PALM_REGIONS,
    REGION_BUDGET,
    REGION_NAMES,
    REGION_RECTS,
    SEGMENTS,
    TaxelLayout,
)

__all__ = [
    "build_taxel_layout",
    "layout_for_side",
    "layout_for_hand",
    "build_shipped_layouts",
    "canonical_uv",
    "SEGMENT_COVER_COS",
    "PALM_COVER_COS",
    "TIP_FRACTION",
    "LAYOUT_VERSION",
]

#: Version string of the layout this module builds.
LAYOUT_VERSION: str = "v1"
#: Minimum cosine between a segment vertex's normal and the segment's volar direction (the
#: volar face and the sides, up to about 117 degrees from volar).
SEGMENT_COVER_COS: float = -0.45
#: Minimum cosine between a palm vertex's normal and the hand's volar direction.
PALM_COVER_COS: float = 0.0
#: Where the tip cap starts along the distal-joint -> fingertip axis
#: (``ttp_rl.hand.regions.vertex_regions(tip_fraction=...)``).
TIP_FRACTION: float = 0.7

# MANO joint indices (see ttp_rl.hand.params): finger -> (MCP/CMC, PIP/MCP, DIP/IP)
_FINGER_JOINTS = {
    "thumb": (13, 14, 15),
    "index": (1, 2, 3),
    "middle": (4, 5, 6),
    "ring": (10, 11, 12),
    "little": (7, 8, 9),
}
_TIP_ORDER = ("thumb", "index", "middle", "ring", "little")  # order of tip_vertex_ids


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _rest_normals_areas(v: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cross = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])  # [F, 3]
    normals = np.zeros_like(v)
    areas = np.zeros(len(v))
    for k in range(3):
        np.add.at(normals, faces[:, k], cross)
        np.add.at(areas, faces[:, k], 0.5 * np.linalg.norm(cross, axis=-1) / 3.0)
    return _unit(normals), areas


def _boundary_vertices(faces: np.ndarray) -> np.ndarray:
    """Bool ``[778]``: vertices on an edge used by one face only (the open wrist rim)."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)  # [3F, 2]
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    rim = np.zeros(NUM_MANO_VERTICES, dtype=bool)
    rim[uniq[counts == 1].ravel()] = True
    return rim


def _minmax(x: np.ndarray, what: str) -> np.ndarray:
    lo, hi = x.min(), x.max()
    if not hi - lo > 1e-9:
        raise ValueError(f"build_taxel_layout: region {what!r} has a degenerate extent {hi - lo!r}")
    return (x - lo) / (hi - lo)


def canonical_uv(n: int) -> np.ndarray:
    """The canonical taxel positions ``[n, 2]`` of a region with ``n`` taxels, ordered by (u, v).

    A Fibonacci lattice in the unit square: ``u_i = (i + 1/2) / n``,
    ``v_i = frac(1/2 + i / phi)``. It depends on ``n`` only, so taxel ``i`` of a region has the
    same (u, v) on every hand.
    """
    i = np.arange(n, dtype=np.float64)
    golden = (1.0 + np.sqrt(5.0)) / 2.0
    return np.stack([(i + 0.5) / n, np.mod(0.5 + i / golden, 1.0)], -1)


def _anchor_vertices(uv: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Distinct vertices (rows of ``uv`` [m, 2]) for the ``targets`` [k, 2], minimising the
    total squared uv distance (an optimal assignment; deterministic)."""
    from scipy.optimize import linear_sum_assignment

    cost = ((targets[:, None, :] - uv[None, :, :]) ** 2).sum(-1)  # [k, m]
    rows, cols = linear_sum_assignment(cost)
    return cols[np.argsort(rows)]


def build_taxel_layout(
    params: HandParams, *, version: str = LAYOUT_VERSION, budget: dict[str, int] | None = None
) -> TaxelLayout:
    """Build the taxel layout of a MANO-interface hand.

    Args:
        params: a :class:`~ttp_rl.hand.params.HandParams` (stand-in or MANO; either side).

    Keyword Args:
        version: the version string to stamp (only ``"v1"`` is defined).
        budget: taxels per region (default :data:`REGION_BUDGET`; another budget makes a
            layout that is not v1's, for experiments).

    Returns:
        The :class:`TaxelLayout` for ``params.side``.

    Raises:
        ValueError: a region has fewer covered vertices than its taxel budget, or a degenerate
            geometry; the message names the region and the counts.
    """
    if version != LAYOUT_VERSION:
        raise ValueError(f"build_taxel_layout builds version {LAYOUT_VERSION!r}, got {version!r}")
    budget = REGION_BUDGET if budget is None else budget
    if set(budget) != set(REGION_NAMES) or min(budget.values()) < 1:
        raise ValueError(f"budget must give >= 1 taxel to each of {REGION_NAMES}, got {budget!r}")
    where = f"build_taxel_layout({getattr(params, 'name', '?')!r}, side={params.side!r})"
    v = params.v_template.detach().cpu().double().numpy()  # [778, 3]
    if v.shape != (NUM_MANO_VERTICES, 3):
        raise ValueError(f"{where}: v_template has shape {list(v.shape)}, expected [778, 3]")
    faces = params.faces.detach().cpu().numpy()  # [1538, 3]
    joints = params.J_regressor.detach().cpu().double().numpy() @ v  # [16, 3]
    tips = v[params.tip_vertex_ids.cpu().numpy()]  # [5, 3]
    tip_of = dict(zip(_TIP_ORDER, tips))
    normals, areas = _rest_normals_areas(v, faces)
    sign = 1.0 if params.side == "right" else -1.0

    mcps = joints[[1, 4, 10, 7]]  # index, middle, ring, little MCPs
    u_axis = _unit(mcps.mean(0) - joints[0])
    across = joints[7] - joints[1]
    across = _unit(across - across.dot(u_axis) * u_axis)  # radial -> ulnar
    volar = sign * np.cross(u_axis, across)

    names = list(vertex_regions(params, tip_fraction=TIP_FRACTION))
    if len(names) != NUM_MANO_VERTICES:
        raise ValueError(f"{where}: vertex_regions gave {len(names)} labels, expected 778")

    region_of = np.full(NUM_MANO_VERTICES, -1)  # index into REGION_NAMES, -1 uncovered
    uv = np.zeros((NUM_MANO_VERTICES, 2))
    # finger segments
    for finger in FINGERS:
        j1, j2, j3 = _FINGER_JOINTS[finger]
        ends = {
            "proximal": (joints[j1], joints[j2]),
            "middle": (joints[j2], joints[j3]),
            "distal": (joints[j3], tip_of[finger]),
            "tip": (joints[j3], tip_of[finger]),
        }
        for seg in SEGMENTS:
            name = f"{finger}_{seg}"
            members = np.asarray([i for i, n in enumerate(names) if n == name])
            if members.size == 0:
                raise ValueError(f"{where}: vertex_regions labels no vertex {name!r}")
            start, end = ends[seg]
            axis = _unit(end - start)
            n_seg = _unit(volar - volar.dot(axis) * axis)
            ulnar = -sign * np.cross(axis, n_seg)
            if seg != "tip":
                members = members[normals[members] @ n_seg > SEGMENT_COVER_COS]
            pts = v[members]
            uv[members, 0] = _minmax((pts - start) @ axis, name)
            uv[members, 1] = _minmax(pts @ ulnar, name)
            region_of[members] = REGION_NAMES.index(name)
    # palm
    palm = np.asarray([i for i, n in enumerate(names) if n == "palm"])
    if palm.size == 0:
        raise ValueError(f"{where}: vertex_regions labels no vertex 'palm'")
    palm = palm[(normals[palm] @ volar > PALM_COVER_COS) & ~_boundary_vertices(faces)[palm]]
    pu = _minmax((v[palm] - joints[0]) @ u_axis, "palm")
    pv = _minmax(v[palm] @ across, "palm")
    for name in PALM_REGIONS:
        _, u0, u1, v0, v1 = REGION_RECTS[name]
        inside = (pu >= u0) & (pv >= v0) & ((pu < u1) | (u1 == 1.0)) & ((pv < v1) | (v1 == 1.0))
        members = palm[inside]
        uv[members, 0] = (pu[inside] - u0) / (u1 - u0)
        uv[members, 1] = (pv[inside] - v0) / (v1 - v0)
        region_of[members] = REGION_NAMES.index(name)

    # taxels
    vertex_to_taxel = np.full(NUM_MANO_VERTICES, -1)
    taxel_vertex, taxel_region, taxel_uv = [], [], []
    for r, name in enumerate(REGION_NAMES):
        members = np.nonzero(region_of == r)[0]
        n_taxels = budget[name]
        if members.size < n_taxels:
            raise ValueError(
                f"{where}: region {name!r} has {members.size} covered vertices, fewer than its "
                f"budget of {n_taxels} taxels"
            )
        targets = canonical_uv(n_taxels)  # [k, 2], ordered by (u, v)
        anchors = members[_anchor_vertices(uv[members], targets)]
        d = np.linalg.norm(v[members, None] - v[None, anchors], axis=-1)  # [m, k]
        vertex_to_taxel[members] = len(taxel_vertex) + np.argmin(d, axis=1)
        taxel_vertex.extend(anchors.tolist())
        taxel_region.extend([r] * n_taxels)
        taxel_uv.append(targets)
    tv = np.asarray(taxel_vertex)
    cell_area = np.zeros(len(tv))
    covered = vertex_to_taxel >= 0
    np.add.at(cell_area, vertex_to_taxel[covered], areas[covered])
    return TaxelLayout(
        version=version,
        side=params.side,
        hand_name=str(params.name),
        region_names=REGION_NAMES,
        taxel_region=torch.as_tensor(np.asarray(taxel_region), dtype=torch.long),
        vertex_to_taxel=torch.as_tensor(vertex_to_taxel, dtype=torch.long),
        taxel_vertex=torch.as_tensor(tv, dtype=torch.long),
        taxel_uv=torch.as_tensor(np.concatenate(taxel_uv), dtype=torch.float32),
        rest_position=torch.as_tensor(v[tv], dtype=torch.float32),
        rest_normal=torch.as_tensor(normals[tv], dtype=torch.float32),
        taxel_area=torch.as_tensor(cell_area, dtype=torch.float32),
    )


def layout_for_side(layout: TaxelLayout, params: HandParams) -> TaxelLayout:
    """The same taxels (indices, regions, uv) on another hand of the same topology.

    Raises ValueError if ``params`` has another vertex count (a different mesh needs
    :func:`build_taxel_layout`).

    Used for the left hand (the right's mirror image): only ``rest_position``, ``rest_normal`` and
    ``taxel_area`` are recomputed from ``params``' rest mesh; ``side`` becomes ``params.side``.
    """
    v = params.v_template.detach().cpu().double().numpy()  # [778, 3]
    if v.shape[0] != layout.num_vertices:
        raise ValueError(
            f"layout_for_side: hand {params.name!r} has {v.shape[0]} vertices, the layout "
            f"{layout.num_vertices}"
        )
    normals, areas = _rest_normals_areas(v, params.faces.detach().cpu().numpy())
    tv = layout.taxel_vertex.numpy()
    v2t = layout.vertex_to_taxel.numpy()
    cell_area = np.zeros(layout.num_taxels)
    np.add.at(cell_area, v2t[v2t >= 0], areas[v2t >= 0])
    return TaxelLayout(
        version=layout.version,
        side=params.side,
        hand_name=str(params.name),
        region_names=layout.region_names,
        taxel_region=layout.taxel_region.clone(),
        vertex_to_taxel=layout.vertex_to_taxel.clone(),
        taxel_vertex=layout.taxel_vertex.clone(),
        taxel_uv=layout.taxel_uv.clone(),
        rest_position=torch.as_tensor(v[tv], dtype=torch.float32),
        rest_normal=torch.as_tensor(normals[tv], dtype=torch.float32),
        taxel_area=torch.as_tensor(cell_area, dtype=torch.float32),
    )


def build_shipped_layouts(
    *, mano_dir: str | Path | None = None
) -> tuple[dict[str, TaxelLayout], dict[str, object]]:
    """Both hands' layouts as shipped: built on the right hand, mirrored to the left.

    Keyword Args:
        mano_dir: folder with the user's MANO files; ``None`` uses ttp_rl's stand-in hand (what
            the shipped asset is built from).

    Returns:
        ``({"left": ..., "right": ...}, meta)`` with ``meta`` describing the source (for the
        asset's JSON).
    """
    from ttp_rl.hand.mano_file import load_mano_file
    from ttp_rl.hand.standin import load_standin_hand

    if mano_dir is None:
        right, left = load_standin_hand("right"), load_standin_hand("left")
    else:
        right = load_mano_file(Path(mano_dir) / "MANO_RIGHT.pkl", side="right")
        left = load_mano_file(Path(mano_dir) / "MANO_LEFT.pkl", side="left")
    layout = build_taxel_layout(right)
    meta = {
        "source_hand": str(right.name),
        "generator": "scripts/make_taxel_layout.py (ttp_rl.spaces.taxel_build)",
        "segment_cover_cos": SEGMENT_COVER_COS,
        "palm_cover_cos": PALM_COVER_COS,
        "tip_fraction": TIP_FRACTION,
        "canonical_uv": "Fibonacci lattice u_i = (i + 1/2) / n, v_i = frac(1/2 + i / phi)",
        "description": (
            "ttp_rl's own 351-taxel layout on the MANO hand surface (NOT UniTacHand's, which is "
            "not public): per-finger proximal/middle/distal volar segments and tip caps, three "
            "volar palm regions; uv per region (u proximal->distal, v radial->ulnar); the left "
            "hand is the mirror image of the right with the same indices."
        ),
    }
    return {"left": layout_for_side(layout, left), "right": layout}, meta


def layout_for_hand(params: HandParams, *, version: str = LAYOUT_VERSION) -> TaxelLayout:
    """The layout whose vertex fields match ``params``' mesh.

    The shipped asset when ``params`` is the hand it was built on (the stand-in), else a layout
    built on ``params`` by :func:`build_taxel_layout` (e.g. for the user's MANO files, whose
    topology differs from the stand-in's). Either way taxel ``i`` has the same region and uv.
    """
    from ttp_rl.spaces.taxels import load_taxel_layout

    shipped = load_taxel_layout(version, side=params.side)
    if shipped.hand_name == params.name:
        return shipped
    return build_taxel_layout(params, version=version)
