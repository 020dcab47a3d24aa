"""Projectors onto the unified tactile space from the MANO hand surface, and the tactile proxy.

- :func:`vertices_to_taxels` / :func:`taxels_to_vertices`: per-vertex signals (HOI-Tac's binary
  contact labels on the 778 MANO vertices) to the 351 taxels and back (for visualisation).
- :func:`patch_vertex_forces` / :func:`patches_to_taxels`: InternData-Tac's contact patches
  (position, normal, force, signed distance) expressed in the MANO hand frame, to taxels.
- :func:`mesh_vertex_normals` / :func:`mesh_vertex_areas`: the mesh quantities the patch projector
  needs.

Every projector returns one hand's reading ``[*B, 351]`` in [0, 1] (the tactile proxy of
benchmarks without touch is in :mod:`ttp_rl.spaces.tactile_proxy`). A hand without a sensor is represented by ``TACTILE_AVAILABLE_KEY`` = False, never by
zeros: these functions only compute values.

Input checks (NaN/inf, shapes, negative forces, out-of-range signals) need one host sync each;
they run unless ``validate=False``.
"""

from __future__ import annotations

import torch

from ttp_rl.spaces.taxels import TaxelLayout

__all__ = [
    "vertices_to_taxels",
    "taxels_to_vertices",
    "mesh_vertex_normals",
    "mesh_vertex_areas",
    "patch_vertex_forces",
    "patches_to_taxels",
    "saturate",
    "check_tensor",
    "check_range",
]


# -- input checks -----------------------------------------------------------------------------
def check_tensor(
    name: str, x: object, tail: tuple[int | None, ...], *, expected: str, finite: bool = True
) -> None:
    """Raise unless ``x`` is a tensor ``[*B, *tail]`` (``None`` = any size) with finite values.

    The error names ``name``, the ``expected`` shape text and the offending value / index. The
    shape check is free; the finiteness check (``finite=True``) is one host sync.
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a tensor {expected}, got {type(x).__name__}")
    shape = tuple(x.shape)
    if len(shape) < len(tail) or any(
        t is not None and s != t for s, t in zip(shape[len(shape) - len(tail) :], tail)
    ):
        raise ValueError(f"{name}: expected shape {expected}, got {list(shape)}")
    if finite and x.is_floating_point() and x.numel() and not bool(torch.isfinite(x).all()):
        bad = x[~torch.isfinite(x)][0]
        idx = (~torch.isfinite(x)).nonzero()[0].tolist()
        raise ValueError(f"{name}: non-finite value {float(bad)!r} at index {idx} ({expected})")


def check_range(name: str, x: torch.Tensor, low: float, high: float | None) -> None:
    """Raise unless every value of ``x`` is in ``[low, high]`` (``high=None``: ``>= low``)."""
    bad = x < low if high is None else (x < low) | (x > high)
    if x.numel() and bool(bad.any()):
        idx = bad.nonzero()[0].tolist()
        rng = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(
            f"{name}: values must be {rng}, got {float(x[tuple(idx)])!r} at index {idx}"
        )


def saturate(value: torch.Tensor, reference: float) -> torch.Tensor:
    """Smooth saturation ``1 - exp(-value / reference)`` of a non-negative quantity into [0, 1).

    ``reference`` is the value that maps to ``1 - 1/e ~ 0.63``; small values map linearly
    (``value / reference``).
    """
    if not reference > 0:
        raise ValueError(f"saturation reference must be > 0, got {reference!r}")
    return -torch.expm1(-value / reference)


# -- per-vertex signals -------------------------------------------------------------------------
def vertices_to_taxels(
    signal: torch.Tensor,
    layout: TaxelLayout,
    *,
    reduce: str = "mean",
    validate: bool = True,
) -> torch.Tensor:
    """Pool a per-vertex signal over each taxel's vertex cell.

    Each covered vertex belongs to exactly one taxel (``layout.vertex_to_taxel``); the taxel value
    is the mean (default) or max of its cell. Vertices the layout leaves uncovered
    (``vertex_to_taxel == -1``, the back of the hand and the wrist) are not represented in the
    tactile space: a contact there does not reach any taxel (by the layout's design).

    Args:
        signal: float ``[*B, 778]`` in [0, 1] (e.g. HOI-Tac's binary contact labels).
        layout: the taxel layout.

    Keyword Args:
        reduce: ``"mean"`` (fraction of the cell in contact) or ``"max"`` (any vertex).
        validate: check shape, finiteness and range (one host sync).

    Returns:
        float ``[*B, 351]`` in [0, 1].

    Examples:
        >>> layout = load_taxel_layout()  # doctest: +SKIP
        >>> vertices_to_taxels(torch.zeros(4, 778), layout).shape  # doctest: +SKIP
        torch.Size([4, 351])
    """
    nv = layout.num_vertices
    if validate:
        check_tensor("signal", signal, (nv,), expected=f"[*B, {nv}]")
        check_range("signal", signal, 0.0, 1.0)
    if not signal.is_floating_point():
        signal = signal.float()
    v2t = layout.vertex_to_taxel.to(signal.device)
    covered = (v2t >= 0).nonzero().squeeze(-1)  # [Vc]
    src = signal.index_select(-1, covered)  # [*B, Vc]
    idx = v2t.index_select(0, covered)  # [Vc]
    out = signal.new_zeros((*signal.shape[:-1], layout.num_taxels))  # [*B, 351]
    if reduce == "mean":
        counts = torch.bincount(idx, minlength=layout.num_taxels).to(signal.dtype)  # [351]
        return out.index_add(-1, idx, src) / counts
    if reduce == "max":
        index = idx.expand(src.shape)  # [*B, Vc]
        return out.scatter_reduce(-1, index, src, reduce="amax", include_self=False)
    raise ValueError(f"reduce must be 'mean' or 'max', got {reduce!r}")


def taxels_to_vertices(
    taxels: torch.Tensor, layout: TaxelLayout, *, fill: float = 0.0, validate: bool = True
) -> torch.Tensor:
    """Paint each taxel's value onto the vertices of its cell (for visualisation).

    Args:
        taxels: float ``[*B, 351]``.
        layout: the taxel layout.

    Keyword Args:
        fill: value of the uncovered vertices (``vertex_to_taxel == -1``); ``float('nan')`` makes
            them stand out.
        validate: check shape and finiteness.

    Returns:
        float ``[*B, 778]``. ``vertices_to_taxels(taxels_to_vertices(x)) == x`` for either reduce.
    """
    nt = layout.num_taxels
    if validate:
        check_tensor("taxels", taxels, (nt,), expected=f"[*B, {nt}]")
    v2t = layout.vertex_to_taxel.to(taxels.device)
    gathered = taxels.index_select(-1, v2t.clamp_min(0))  # [*B, 778]
    return torch.where(v2t >= 0, gathered, torch.full_like(gathered, fill))


# -- mesh quantities ---------------------------------------------------------------------------
def _face_cross(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    f = faces.to(vertices.device)
    v0 = vertices.index_select(-2, f[:, 0])  # [*B, F, 3]
    v1 = vertices.index_select(-2, f[:, 1])
    v2 = vertices.index_select(-2, f[:, 2])
    return torch.linalg.cross(v1 - v0, v2 - v0)  # [*B, F, 3], norm = 2 * face area


def _scatter_faces(values: torch.Tensor, faces: torch.Tensor, num_vertices: int) -> torch.Tensor:
    """Add a per-face value ``[*B, F, C]`` to each of the face's three vertices."""
    f = faces.to(values.device)
    out = values.new_zeros((*values.shape[:-2], num_vertices, values.shape[-1]))  # [*B, V, C]
    for k in range(3):
        out = out.index_add(-2, f[:, k], values)
    return out


def mesh_vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted outward vertex normals of a triangle mesh.

    Args:
        vertices: float ``[*B, V, 3]``.
        faces: long ``[F, 3]``, counter-clockwise seen from outside (MANO's convention).

    Returns:
        float ``[*B, V, 3]`` unit normals.
    """
    cross = _face_cross(vertices, faces)  # [*B, F, 3]
    summed = _scatter_faces(cross, faces, vertices.shape[-2])  # [*B, V, 3]
    return torch.nn.functional.normalize(summed, dim=-1)


def mesh_vertex_areas(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Barycentric vertex areas (a third of each incident face's area), float ``[*B, V]``."""
    area = 0.5 * torch.linalg.vector_norm(_face_cross(vertices, faces), dim=-1)  # [*B, F]
    return _scatter_faces(area.unsqueeze(-1) / 3.0, faces, vertices.shape[-2]).squeeze(-1)


# -- contact patches (InternData-Tac) ------------------------------------------------------------
def _check_patches(
    positions: torch.Tensor,
    normals: torch.Tensor,
    forces: torch.Tensor,
    distances: torch.Tensor,
    valid: torch.Tensor,
    vertices: torch.Tensor,
    vertex_normals: torch.Tensor,
    num_vertices: int,
) -> None:
    check_tensor("positions", positions, (None, 3), expected="[*B, P, 3]")
    batch, p = positions.shape[:-2], positions.shape[-2]
    for name, x, tail, exp in (
        ("normals", normals, (p, 3), f"[*B, {p}, 3]"),
        ("forces", forces, (p,), f"[*B, {p}]"),
        ("distances", distances, (p,), f"[*B, {p}]"),
        ("valid", valid, (p,), f"[*B, {p}]"),
        ("vertices", vertices, (num_vertices, 3), f"[*B, {num_vertices}, 3]"),
        ("vertex_normals", vertex_normals, (num_vertices, 3), f"[*B, {num_vertices}, 3]"),
    ):
        check_tensor(name, x, tail, expected=exp)
        if tuple(x.shape[: x.ndim - len(tail)]) != tuple(batch):
            raise ValueError(
                f"{name}: batch shape {list(x.shape[: x.ndim - len(tail)])} differs from "
                f"positions' {list(batch)} (expected {exp})"
            )
    if valid.dtype != torch.bool:
        raise TypeError(f"valid must be a bool tensor [*B, P], got dtype {valid.dtype}")
    check_range("forces", torch.where(valid, forces, torch.zeros_like(forces)), 0.0, None)
    norm = torch.linalg.vector_norm(normals, dim=-1)
    if bool((valid & (norm < 1e-9)).any()):
        idx = (valid & (norm < 1e-9)).nonzero()[0].tolist()
        raise ValueError(f"normals: a valid patch has a zero normal at index {idx}")


def _patch_kernel(
    positions: torch.Tensor,
    normals: torch.Tensor,
    vertices: torch.Tensor,
    vertex_normals: torch.Tensor,
    sigma: float,
    cutoff: float,
    facing_cos: float,
) -> torch.Tensor:
    """Unnormalised Gaussian kernel ``[*B, P, V]`` (peak 1), zero on non-facing / far vertices."""
    d2 = (positions.unsqueeze(-2) - vertices.unsqueeze(-3)).square().sum(-1)  # [*B, P, V]
    n_p = torch.nn.functional.normalize(normals, dim=-1)  # [*B, P, 3]
    n_v = torch.nn.functional.normalize(vertex_normals, dim=-1)  # [*B, V, 3]
    facing = torch.einsum("...pc,...vc->...pv", n_p, n_v) > facing_cos  # [*B, P, V]
    near = d2 <= (cutoff * sigma) ** 2
    return torch.exp(-d2 / (2.0 * sigma**2)) * (facing & near)


def _disperse(k: torch.Tensor, forces: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Split each active patch's force over its kernel ``k`` [*B, P, V] -> ``[*B, V]`` (N)."""
    weights = k / k.sum(-1, keepdim=True).clamp_min(torch.finfo(k.dtype).tiny)  # [*B, P, V]
    active = torch.where(valid & (forces > 0), forces, torch.zeros_like(forces))  # [*B, P]
    return torch.einsum("...p,...pv->...v", active, weights)  # [*B, V]


def patch_vertex_forces(
    positions: torch.Tensor,
    normals: torch.Tensor,
    forces: torch.Tensor,
    valid: torch.Tensor,
    vertices: torch.Tensor,
    vertex_normals: torch.Tensor,
    *,
    sigma: float = 0.005,
    cutoff: float = 3.0,
    facing_cos: float = 0.0,
    validate: bool = True,
) -> torch.Tensor:
    """Disperse each active contact patch's force onto the hand vertices near it (N per vertex).

    A patch ``p`` is active when ``valid`` and ``forces > 0``. Its force is split over the vertices
    ``v`` on the contact side with weights ``k_pv / sum_v k_pv``, where
    ``k_pv = exp(-|x_v - x_p|^2 / (2 sigma^2))`` for vertices within ``cutoff * sigma`` whose
    outward normal faces the patch (``n_v . n_p > facing_cos``), else 0. So the force is
    conserved: ``sum_v F_v = sum_p F_p`` over active patches that have at least one such vertex;
    a patch with none (further than ``cutoff * sigma`` from the facing surface) does not touch
    the hand and contributes nothing.

    Args:
        positions: float ``[*B, P, 3]`` patch positions in the MANO hand frame (m), at the hand
            surface.
        normals: float ``[*B, P, 3]`` contact normals, pointing OUT of the hand (the direction of
            the hand's outward surface normal at the contact; flip SAPIEN's body0->body1 normal
            accordingly). Need not be unit.
        forces: float ``[*B, P]`` normal force magnitudes (N, >= 0).
        valid: bool ``[*B, P]``; False entries are padding.
        vertices: float ``[*B, 778, 3]`` the posed hand in the same frame.
        vertex_normals: float ``[*B, 778, 3]`` its outward vertex normals
            (:func:`mesh_vertex_normals`).

    Keyword Args:
        sigma: kernel width (m), 5 mm by default.
        cutoff: kernel support in units of ``sigma``.
        facing_cos: minimum cosine between vertex and patch normals for a vertex to be on the
            contact side (0: within 90 degrees).
        validate: check inputs (one host sync).

    Returns:
        float ``[*B, 778]`` force per vertex (N).
    """
    if validate:
        _check_patches(
            positions, normals, forces, torch.zeros_like(forces), valid, vertices,
            vertex_normals, vertices.shape[-2],
        )  # fmt: skip
    k = _patch_kernel(positions, normals, vertices, vertex_normals, sigma, cutoff, facing_cos)
    return _disperse(k, forces, valid)


def patches_to_taxels(
    positions: torch.Tensor,
    normals: torch.Tensor,
    forces: torch.Tensor,
    distances: torch.Tensor,
    valid: torch.Tensor,
    vertices: torch.Tensor,
    vertex_normals: torch.Tensor,
    layout: TaxelLayout,
    *,
    sigma: float = 0.005,
    cutoff: float = 3.0,
    facing_cos: float = 0.0,
    pressure_ref: float = 1.0e4,
    near_distance: float = 0.01,
    decay_distance: float = 0.003,
    validate: bool = True,
) -> torch.Tensor:
    """InternData-Tac contact patches -> one hand's 351 taxels in [0, 1].

    ttp_rl's reading of the paper's one-line description ("active contact patches are transformed
    into the MANO frame, dispersed to adjacent vertices via a Gaussian kernel, and converted to
    local vertex pressure ...; near-surface zero-force patches are converted into a
    distance-decayed pseudo-contact signal"):

    1. Force term. Active patches (``valid``, ``forces > 0``) are spread onto vertices by
       :func:`patch_vertex_forces`. A taxel's pressure is the force on its vertex cell divided by
       the cell's rest area (``layout.taxel_area``), i.e. the area-weighted mean of the vertex
       pressures; it is mapped to [0, 1) by ``1 - exp(-pressure / pressure_ref)``.
    2. Pseudo-contact. A valid patch with ``forces == 0`` and signed gap
       ``distances < near_distance`` contributes ``exp(-max(distance, 0) / decay_distance)``
       (1 for touching or penetrating gaps), times the same Gaussian kernel with peak 1, on the
       facing vertices; a taxel takes the max over its cell's vertices and the patches.
    3. The taxel value is the max of the two terms. Zero-force patches at or beyond
       ``near_distance`` give nothing.

    Args:
        positions, normals, forces, valid, vertices, vertex_normals: as in
            :func:`patch_vertex_forces` (shapes ``[*B, P, 3]``, ``[*B, P, 3]``, ``[*B, P]``,
            ``[*B, P]``, ``[*B, 778, 3]``, ``[*B, 778, 3]``).
        distances: float ``[*B, P]`` signed gap between patch and hand (m; < 0 penetrating).
        layout: the taxel layout (its ``vertex_to_taxel`` and ``taxel_area``).

    Keyword Args:
        sigma, cutoff, facing_cos: the kernel (see :func:`patch_vertex_forces`).
        pressure_ref: pressure (Pa) that maps to ``1 - 1/e``; 1e4 Pa = 1 N/cm^2.
        near_distance: gap (m) below which a zero-force patch is a pseudo-contact (1 cm).
        decay_distance: decay length (m) of the pseudo-contact (3 mm).
        validate: check inputs (one host sync).

    Returns:
        float ``[*B, 351]`` in [0, 1].
    """
    nv = layout.num_vertices
    if validate:
        _check_patches(positions, normals, forces, distances, valid, vertices, vertex_normals, nv)
    k = _patch_kernel(positions, normals, vertices, vertex_normals, sigma, cutoff, facing_cos)
    vertex_force = _disperse(k, forces, valid)  # [*B, V]

    v2t = layout.vertex_to_taxel.to(vertex_force.device)
    covered = (v2t >= 0).nonzero().squeeze(-1)  # [Vc]
    idx = v2t.index_select(0, covered)  # [Vc]
    nt = layout.num_taxels
    taxel_force = vertex_force.new_zeros((*vertex_force.shape[:-1], nt)).index_add(
        -1, idx, vertex_force.index_select(-1, covered)
    )  # [*B, 351]
    area = layout.taxel_area.to(taxel_force)
    force_term = saturate(taxel_force / area, pressure_ref)  # [*B, 351]

    near = valid & (forces == 0) & (distances < near_distance)  # [*B, P]
    decay = torch.exp(-distances.clamp_min(0.0) / decay_distance) * near  # [*B, P]
    if k.shape[-2]:
        vertex_pseudo = (k * decay.unsqueeze(-1)).amax(-2)  # [*B, V]
    else:  # no patch slots at all
        vertex_pseudo = torch.zeros_like(vertex_force)
    pseudo_term = vertex_force.new_zeros(force_term.shape).scatter_reduce(
        -1, idx.expand((*vertex_pseudo.shape[:-1], idx.shape[0])),
        vertex_pseudo.index_select(-1, covered), reduce="amax", include_self=True,
    )  # fmt: skip
    return torch.maximum(force_term, pseudo_term)
