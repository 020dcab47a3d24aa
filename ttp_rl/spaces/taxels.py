"""ttp_rl's own 351-taxel layout on the MANO hand surface (the unified tactile space).

The paper follows UniTacHand: ``D_tac = 351`` taxels per hand on the MANO surface. UniTacHand's UV
map and its 891 -> 351 mask are not public, so ttp_rl defines and ships its OWN region-labelled
layout (``taxel_layout_v1``). It is not UniTacHand's layout: only the count and the idea (taxels
on the MANO surface, grouped by hand region) are shared.

Design of v1:

- Regions (:data:`REGION_NAMES`): per finger (thumb, index, middle, ring, little) the volar side of
  the ``proximal``, ``middle`` and ``distal`` segments plus the whole fingertip cap ``tip``; the
  volar palm split into ``palm_thenar`` (wrist half, thumb side), ``palm_hypothenar`` (wrist half,
  little-finger side) and ``palm_distal`` (the half under the finger bases). The back of the hand,
  the dorsal side of the finger segments and the wrist rim are uncovered (``vertex_to_taxel ==
  -1``), like a tactile glove and UniTacHand's mostly volar layout.
- A fixed budget per region (:data:`REGION_BUDGET`, sums to 351), densest on the fingertips (the
  paper's statistics: fingertip contacts dominate).
- A per-region ``(u, v)`` in [0, 1]: ``u`` runs along the segment axis from its proximal end
  (0) to its distal end (1) (for the palm: wrist 0 -> finger bases 1), ``v`` across it from the
  radial / thumb side (0) to the ulnar / little-finger side (1). Because ``v`` is anatomical, the
  left hand's layout is the mirror image of the right's with identical indices and uv.
- Regions tile a group rectangle (:data:`REGION_RECTS`: a finger's four regions stack along its
  ``u``; the palm's three split the palm rectangle), which robot projectors use to map sensor
  grids that span several regions (:func:`group_uv`).

The build (:func:`ttp_rl.spaces.taxel_build.build_taxel_layout`) is deterministic and runs on any
MANO-interface hand (ttp_rl's stand-in or a user's MANO file): covered vertices per region by a
volar test, uv by projection on the rest pose's joint axes, fixed canonical uv per taxel, each
anchored at the best-matching vertex, each covered vertex joining its nearest anchor's cell.

Taxel ``i`` means the same thing (region and canonical uv) on every hand, but the vertex fields
(``vertex_to_taxel``, ``taxel_vertex``, rest geometry) belong to the mesh the layout was built
on (``hand_name``): the stand-in's topology is not MANO's. The shipped asset is built on the
stand-in; with real MANO files use :func:`ttp_rl.spaces.taxel_build.layout_for_hand`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import torch

from ttp_rl.keys import HAND_NAMES, NUM_TAXELS

__all__ = [
    "FINGERS",
    "SEGMENTS",
    "PALM_REGIONS",
    "REGION_NAMES",
    "REGION_BUDGET",
    "REGION_RECTS",
    "NUM_MANO_VERTICES",
    "TaxelLayout",
    "TENSOR_FIELDS",
    "group_uv",
    "layout_asset_paths",
    "save_taxel_layouts",
    "load_taxel_layout",
]

#: Number of MANO mesh vertices.
NUM_MANO_VERTICES: int = 778
#: Finger names (anatomical; MANO's "pinky" is ttp_rl's "little").
FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
#: Finger segments from the palm outwards (for the thumb: metacarpal, proximal and distal
#: phalanx, then the cap).
SEGMENTS: tuple[str, ...] = ("proximal", "middle", "distal", "tip")
#: Palm sub-regions.
PALM_REGIONS: tuple[str, ...] = ("palm_thenar", "palm_hypothenar", "palm_distal")
#: Taxel regions, in taxel order.
REGION_NAMES: tuple[str, ...] = (
    *(f"{f}_{s}" for f in FINGERS for s in SEGMENTS),
    *PALM_REGIONS,
)

_FINGER_BUDGET = {"proximal": 14, "middle": 14, "distal": 8, "tip": 13}
_THUMB_BUDGET = {"proximal": 14, "middle": 20, "distal": 15, "tip": 14}
#: Taxels per region (sums to 351). Fingertips are the densest per unit area (about 6 taxels per
#: cm^2 on the stand-in, the palm about 1.5); the budget uses at most about 80 % of each region's
#: covered vertices on the (coarse) stand-in hand, so a taxel cell holds 1 to 4 vertices.
REGION_BUDGET: dict[str, int] = {
    **{f"thumb_{s}": _THUMB_BUDGET[s] for s in SEGMENTS},
    **{f"{f}_{s}": _FINGER_BUDGET[s] for f in FINGERS[1:] for s in SEGMENTS},
    "palm_thenar": 10,
    "palm_hypothenar": 32,
    "palm_distal": 50,
}
assert set(REGION_BUDGET) == set(REGION_NAMES) and sum(REGION_BUDGET.values()) == NUM_TAXELS

#: region -> (group, u0, u1, v0, v1): the region's rectangle in its group's (u, v) square.
REGION_RECTS: dict[str, tuple[str, float, float, float, float]] = {
    **{
        f"{f}_{s}": (f, i / len(SEGMENTS), (i + 1) / len(SEGMENTS), 0.0, 1.0)
        for f in FINGERS
        for i, s in enumerate(SEGMENTS)
    },
    "palm_thenar": ("palm", 0.0, 0.5, 0.0, 0.5),
    "palm_hypothenar": ("palm", 0.0, 0.5, 0.5, 1.0),
    "palm_distal": ("palm", 0.5, 1.0, 0.0, 1.0),
}


@dataclass(frozen=True, eq=False)
class TaxelLayout:
    """One hand's taxel layout (see the module docstring for its design).

    Attributes:
        version: layout version, e.g. ``"v1"``.
        side: ``"left"`` or ``"right"``.
        hand_name: the hand mesh the vertex fields refer to (``HandParams.name``, e.g.
            ``"standin-v1"`` or ``"mano"``).
        region_names: the taxel regions, in order.
        taxel_region: long ``[351]``, index into ``region_names``.
        vertex_to_taxel: long ``[778]``, each mesh vertex's taxel; ``-1`` for uncovered vertices.
        taxel_vertex: long ``[351]``, the anchor vertex of each taxel (in its own cell).
        taxel_uv: float ``[351, 2]``, the taxel's (u, v) in its region, in [0, 1].
        rest_position: float ``[351, 3]``, the anchor's position on the rest mesh (m).
        rest_normal: float ``[351, 3]``, unit outward normal there.
        taxel_area: float ``[351]``, rest-mesh area of the taxel's vertex cell (m^2, > 0).
    """

    version: str
    side: str
    hand_name: str
    region_names: tuple[str, ...]
    taxel_region: torch.Tensor
    vertex_to_taxel: torch.Tensor
    taxel_vertex: torch.Tensor
    taxel_uv: torch.Tensor
    rest_position: torch.Tensor
    rest_normal: torch.Tensor
    taxel_area: torch.Tensor

    def __post_init__(self) -> None:
        if self.side not in HAND_NAMES:
            raise ValueError(f"TaxelLayout.side must be one of {HAND_NAMES}, got {self.side!r}")
        nt = int(self.taxel_region.shape[0]) if self.taxel_region.ndim == 1 else -1
        nv = int(self.vertex_to_taxel.shape[0]) if self.vertex_to_taxel.ndim == 1 else -1
        spec = {
            "taxel_region": ((nt,), False),
            "vertex_to_taxel": ((nv,), False),
            "taxel_vertex": ((nt,), False),
            "taxel_uv": ((nt, 2), True),
            "rest_position": ((nt, 3), True),
            "rest_normal": ((nt, 3), True),
            "taxel_area": ((nt,), True),
        }
        for name, (shape, is_float) in spec.items():
            x = getattr(self, name)
            if not isinstance(x, torch.Tensor) or tuple(x.shape) != shape or -1 in shape:
                got = list(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
                raise ValueError(f"TaxelLayout.{name}: expected shape {list(shape)}, got {got}")
            if x.is_floating_point() != is_float:
                raise ValueError(f"TaxelLayout.{name}: wrong dtype {x.dtype}")
        if not bool(
            ((self.taxel_region >= 0) & (self.taxel_region < len(self.region_names))).all()
        ):
            raise ValueError("TaxelLayout.taxel_region: indices outside region_names")
        if not bool(((self.vertex_to_taxel >= -1) & (self.vertex_to_taxel < nt)).all()):
            raise ValueError(f"TaxelLayout.vertex_to_taxel: values must be in [-1, {nt})")
        if not bool((self.vertex_to_taxel[self.taxel_vertex] == torch.arange(nt)).all()):
            raise ValueError("TaxelLayout.taxel_vertex: an anchor lies outside its own cell")
        if not bool(((self.taxel_uv >= 0) & (self.taxel_uv <= 1)).all()):
            raise ValueError("TaxelLayout.taxel_uv: values must be in [0, 1]")
        if not bool((self.taxel_area > 0).all()):
            raise ValueError("TaxelLayout.taxel_area: every taxel cell needs a positive area")

    @property
    def num_taxels(self) -> int:
        """Number of taxels (351 for v1)."""
        return int(self.taxel_region.shape[0])

    @property
    def num_vertices(self) -> int:
        """Number of mesh vertices (778)."""
        return int(self.vertex_to_taxel.shape[0])

    def region_taxels(self, region: str) -> torch.Tensor:
        """Long ``[n]`` indices of the taxels of ``region`` (in (u, v) order)."""
        if region not in self.region_names:
            raise KeyError(
                f"unknown taxel region {region!r}; known: {', '.join(self.region_names)}"
            )
        return (self.taxel_region == self.region_names.index(region)).nonzero().squeeze(-1)

    def region_mask(self, regions: str | tuple[str, ...] | list[str]) -> torch.Tensor:
        """Bool ``[351]``: True on the taxels of ``regions``."""
        names = (regions,) if isinstance(regions, str) else tuple(regions)
        mask = torch.zeros(self.num_taxels, dtype=torch.bool)
        for name in names:
            mask[self.region_taxels(name)] = True
        return mask

    def cell_sizes(self) -> torch.Tensor:
        """Long ``[351]``: number of vertices in each taxel's cell (all >= 1)."""
        covered = self.vertex_to_taxel[self.vertex_to_taxel >= 0]
        return torch.bincount(covered, minlength=self.num_taxels)

    def equals(self, other: TaxelLayout) -> bool:
        """Exact equality of every field."""
        if (self.version, self.side, self.hand_name, self.region_names) != (
            other.version,
            other.side,
            other.hand_name,
            other.region_names,
        ):
            return False
        return all(torch.equal(getattr(self, k), getattr(other, k)) for k in TENSOR_FIELDS)


#: The tensor fields of :class:`TaxelLayout`.
TENSOR_FIELDS: tuple[str, ...] = (
    "taxel_region",
    "vertex_to_taxel",
    "taxel_vertex",
    "taxel_uv",
    "rest_position",
    "rest_normal",
    "taxel_area",
)


def group_uv(
    layout: TaxelLayout, regions: tuple[str, ...] | list[str]
) -> tuple[torch.Tensor, torch.Tensor]:
    """The taxels of ``regions`` with uv in the bounding rectangle of those regions.

    Regions of one group (a finger, or the palm) tile the group's unit square
    (:data:`REGION_RECTS`); this maps each taxel's region-local uv into the group square, then
    rescales it to the bounding box of the requested regions, so e.g. a sensor pad spanning
    ``("index_proximal", "index_middle")`` sees one (u, v) square over both.

    Args:
        layout: the taxel layout.
        regions: regions of ONE group.

    Returns:
        ``(index, uv)``: long ``[n]`` taxel indices and float ``[n, 2]`` uv in [0, 1].
    """
    regions = tuple(regions)
    if not regions:
        raise ValueError("group_uv: regions must not be empty")
    unknown = [r for r in regions if r not in REGION_RECTS]
    if unknown:
        raise KeyError(f"group_uv: unknown regions {unknown!r}; known: {', '.join(REGION_RECTS)}")
    groups = {REGION_RECTS[r][0] for r in regions}
    if len(groups) != 1:
        raise ValueError(f"group_uv: regions {regions!r} span several groups {sorted(groups)}")
    rects = torch.tensor([REGION_RECTS[r][1:] for r in regions], dtype=torch.float64)  # [R, 4]
    u_lo, u_hi = float(rects[:, 0].min()), float(rects[:, 1].max())
    v_lo, v_hi = float(rects[:, 2].min()), float(rects[:, 3].max())
    index, uv = [], []
    for r, (u0, u1, v0, v1) in zip(regions, rects.tolist()):
        idx = layout.region_taxels(r)
        local = layout.taxel_uv[idx].double()  # [n_r, 2]
        gu = u0 + local[:, 0] * (u1 - u0)
        gv = v0 + local[:, 1] * (v1 - v0)
        uv.append(torch.stack([(gu - u_lo) / (u_hi - u_lo), (gv - v_lo) / (v_hi - v_lo)], -1))
        index.append(idx)
    return torch.cat(index), torch.cat(uv).to(layout.taxel_uv.dtype)


# -- storage ------------------------------------------------------------------------------------
#: Fields equal on both hands (stored once); the others are stored per side.
SHARED_FIELDS: tuple[str, ...] = ("taxel_region", "vertex_to_taxel", "taxel_vertex", "taxel_uv")
_SIDE_FIELDS: tuple[str, ...] = ("rest_position", "rest_normal", "taxel_area")
_FORMAT = "ttp_rl.taxel_layout"
_ASSET_DIR = Path(__file__).resolve().parent.parent / "assets" / "tactile"


def layout_asset_paths(
    version: str = "v1", directory: str | Path | None = None
) -> tuple[Path, Path]:
    """``(safetensors, json)`` paths of layout ``version`` (default: the shipped assets)."""
    base = Path(directory) if directory is not None else _ASSET_DIR
    return base / f"taxel_layout_{version}.safetensors", base / f"taxel_layout_{version}.json"


def save_taxel_layouts(
    layouts: dict[str, TaxelLayout], directory: str | Path, *, meta: dict | None = None
) -> tuple[Path, Path]:
    """Write both hands' layouts as ``taxel_layout_<version>.safetensors`` + ``.json``.

    Args:
        layouts: ``{"left": ..., "right": ...}``; they must share version, regions and the
            :data:`SHARED_FIELDS` (the left hand is the right's mirror image).
        directory: where to write.

    Keyword Args:
        meta: extra JSON-serialisable description (source hand, generator, ...).

    Returns:
        The two paths written.
    """
    from safetensors.torch import save_file

    if set(layouts) != set(HAND_NAMES):
        raise ValueError(f"layouts must have exactly the sides {HAND_NAMES}, got {sorted(layouts)}")
    right, left = layouts["right"], layouts["left"]
    for side, lay in layouts.items():
        if lay.side != side:
            raise ValueError(f"layouts[{side!r}] has side {lay.side!r}")
    if (left.version, left.hand_name, left.region_names) != (
        right.version,
        right.hand_name,
        right.region_names,
    ):
        raise ValueError("left and right layouts differ in version, hand_name or region_names")
    for name in SHARED_FIELDS:
        if not torch.equal(getattr(left, name), getattr(right, name)):
            raise ValueError(f"left and right layouts differ in {name!r} (must be mirror images)")
    tensors = {name: getattr(right, name).contiguous() for name in SHARED_FIELDS}
    for side, lay in layouts.items():
        tensors.update({f"{side}.{name}": getattr(lay, name).contiguous() for name in _SIDE_FIELDS})
    st_path, json_path = layout_asset_paths(right.version, directory)
    st_path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(st_path))
    info = {
        "format": _FORMAT,
        "version": right.version,
        "num_taxels": right.num_taxels,
        "num_vertices": right.num_vertices,
        "region_names": list(right.region_names),
        "region_budget": {
            r: int((right.taxel_region == i).sum()) for i, r in enumerate(right.region_names)
        },
        "region_rects": {r: list(rect) for r, rect in REGION_RECTS.items()},
        "sides": list(HAND_NAMES),
        "hand_name": right.hand_name,
        "safetensors_sha256": hashlib.sha256(st_path.read_bytes()).hexdigest(),
        **(meta or {}),
    }
    json_path.write_text(json.dumps(info, indent=2) + "\n")
    return st_path, json_path


def load_taxel_layout(
    version: str = "v1", *, side: str = "right", directory: str | Path | None = None
) -> TaxelLayout:
    """Load a stored taxel layout (default: ttp_rl's shipped v1).

    Args:
        version: layout version.

    Keyword Args:
        side: ``"right"`` or ``"left"``.
        directory: folder holding ``taxel_layout_<version>.{safetensors,json}`` (default: the
            package's ``assets/tactile``).

    Raises:
        FileNotFoundError: missing files; ValueError: a checksum, version, region or shape
            mismatch (naming the file and the field).

    Examples:
        >>> layout = load_taxel_layout("v1", side="right")
        >>> layout.num_taxels, layout.num_vertices
        (351, 778)
    """
    from safetensors.torch import load_file

    if side not in HAND_NAMES:
        raise ValueError(f"side must be one of {HAND_NAMES}, got {side!r}")
    st_path, json_path = layout_asset_paths(version, directory)
    for p in (st_path, json_path):
        if not p.is_file():
            raise FileNotFoundError(
                f"taxel layout {version!r}: missing file {str(p)!r} (regenerate it with "
                "scripts/make_taxel_layout.py)"
            )
    info = json.loads(json_path.read_text())
    missing_meta = [k for k in ("hand_name", "region_names", "num_taxels") if k not in info]
    if missing_meta:
        raise ValueError(f"{str(json_path)!r}: missing entries {missing_meta!r}")
    if info.get("format") != _FORMAT or info.get("version") != version:
        raise ValueError(
            f"{str(json_path)!r}: expected format {_FORMAT!r} version {version!r}, got "
            f"{info.get('format')!r} version {info.get('version')!r}"
        )
    digest = hashlib.sha256(st_path.read_bytes()).hexdigest()
    if digest != info.get("safetensors_sha256"):
        raise ValueError(
            f"{str(st_path)!r}: sha256 {digest} does not match {info.get('safetensors_sha256')!r} "
            f"recorded in {str(json_path)!r}"
        )
    tensors = load_file(str(st_path))
    fields = {name: tensors.get(name) for name in SHARED_FIELDS}
    fields.update({name: tensors.get(f"{side}.{name}") for name in _SIDE_FIELDS})
    missing = [k for k, x in fields.items() if x is None]
    if missing:
        raise ValueError(f"{str(st_path)!r}: missing tensors {missing!r} for side {side!r}")
    layout = TaxelLayout(
        version=version,
        side=side,
        hand_name=str(info["hand_name"]),
        region_names=tuple(info["region_names"]),
        **fields,
    )
    if layout.num_taxels != info.get("num_taxels") or layout.num_vertices != info.get(
        "num_vertices"
    ):
        raise ValueError(
            f"{str(st_path)!r}: {layout.num_taxels} taxels / {layout.num_vertices} vertices, but "
            f"{str(json_path)!r} records {info.get('num_taxels')!r} / {info.get('num_vertices')!r}"
        )
    return layout
