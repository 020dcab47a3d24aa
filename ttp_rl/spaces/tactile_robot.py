"""Projectors from robot tactile sensors onto one hand's 351 taxels, and their registry.

Each projector is a small ``nn.Module`` with a common call signature ``projector(reading) ->
[*B, 351]`` (values in [0, 1]) and two attributes: ``available`` (False only for "none") and
``coverage`` (bool ``[351]``, the taxels the sensor maps to; the others read 0, which means "no
contact" on a hand whose sensor is available). A hand without a sensor is represented by
``TACTILE_AVAILABLE_KEY`` = False, never by zeros. Look one up by the embodiment's sensor kind
with :func:`make_tactile_projector`:

============================  ============================================  =====================
kind                          reading                                       class
============================  ============================================  =====================
``"mano_surface"``            per-vertex signal ``[*B, 778]`` in [0, 1]     MANOSurfaceProjector
``"inspire_piezo"``           Inspire RH56DFTP cell grids                   InspirePiezoProjector
``"fingertip_3axis"``         fingertip forces ``[*B, n_fingers, 3]`` (N)   FingertipForceProjector
``"gripper_gel_pad"``         pad indentation ``[*B, 2, H, W]`` (m)         GripperPadProjector
``"cell_grid"``               named cell grids, flat ``[*B, cells]``        CellGridProjector
``"none"``                    (no sensor)                                   NoTactileSensor
============================  ============================================  =====================

Sensor grids map onto taxels through the layout's uv: grid rows run along ``u`` (row 0 at the
proximal end), columns along ``v`` (column 0 on the radial / thumb side); readings in another
orientation must be flipped by the caller. The projectors' base classes and the grid machinery
(:func:`~ttp_rl.spaces.tactile_grid.grid_to_taxel_weights`, re-exported here) are in
:mod:`ttp_rl.spaces.tactile_grid`.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ttp_rl.spaces.tactile import check_range, check_tensor, saturate, vertices_to_taxels
from ttp_rl.spaces.tactile_grid import (
    CellGridProjector,
    _GridProjector,
    _numpy_ready,
    _Projector,
    grid_to_taxel_weights,
)
from ttp_rl.spaces.taxels import TaxelLayout, group_uv

__all__ = [
    "INSPIRE_GRIDS",
    "INSPIRE_NUM_CELLS",
    "grid_to_taxel_weights",
    "MANOSurfaceProjector",
    "InspirePiezoProjector",
    "FingertipForceProjector",
    "GripperPadProjector",
    "NoTactileSensor",
    "CellGridProjector",
    "TACTILE_PROJECTORS",
    "make_tactile_projector",
    "embodiment_projector",
]

#: Inspire RH56DFTP tactile arrays: name -> (rows, cols, regions they cover). The order of this
#: dict is the order of the flat ``[*B, 1062]`` reading (each grid flattened row-major): little,
#: ring, middle, index, thumb, palm -- the vendor's register order as ttp_rl reads the manual;
#: check it against your firmware. "tip" is the 3x3 array on the finger end, "nail" the 12x8
#: array on the distal phalanx's volar face, "pad" the proximal phalanx's array, which on the
#: MANO hand spans the proximal and middle segments.
INSPIRE_GRIDS: dict[str, tuple[int, int, tuple[str, ...]]] = {
    **{
        name: grid
        for f in ("little", "ring", "middle", "index")
        for name, grid in (
            (f"{f}_tip", (3, 3, (f"{f}_tip",))),
            (f"{f}_nail", (12, 8, (f"{f}_distal",))),
            (f"{f}_pad", (10, 8, (f"{f}_proximal", f"{f}_middle"))),
        )
    },
    "thumb_tip": (3, 3, ("thumb_tip",)),
    "thumb_nail": (12, 8, ("thumb_distal",)),
    "thumb_middle": (3, 3, ("thumb_middle",)),
    "thumb_pad": (12, 8, ("thumb_proximal",)),
    "palm": (8, 14, ("palm_thenar", "palm_hypothenar", "palm_distal")),
}
#: Cells per Inspire hand (1,062).
INSPIRE_NUM_CELLS: int = sum(r * c for r, c, _ in INSPIRE_GRIDS.values())


class MANOSurfaceProjector(_Projector):
    """Per-vertex signal on the MANO mesh -> taxels (:func:`vertices_to_taxels`).

    Args:
        layout: the taxel layout.

    Keyword Args:
        reduce: ``"mean"`` or ``"max"`` over each taxel's vertex cell.
        validate: check values for NaN/inf and range (one host sync per call).
    """

    kind = "mano_surface"

    def __init__(self, layout: TaxelLayout, *, reduce: str = "mean", validate: bool = True) -> None:
        super().__init__(layout, validate=validate)
        self.layout = layout
        self.reduce = reduce
        self.coverage.fill_(True)

    def forward(self, reading: torch.Tensor) -> torch.Tensor:
        """``reading`` float ``[*B, 778]`` in [0, 1] -> ``[*B, 351]``."""
        return vertices_to_taxels(reading, self.layout, reduce=self.reduce, validate=self.validate)


class InspirePiezoProjector(_GridProjector):
    """Inspire RH56DFTP piezoresistive arrays (:data:`INSPIRE_GRIDS`) -> taxels.

    Args:
        layout: the taxel layout.

    Keyword Args:
        full_scale: the raw reading that means full pressure (the RH56DFTP reports 0..4095);
            readings are divided by it and must lie in ``[0, full_scale]``.
        validate: check values for NaN/inf and range (one host sync per call).
    """

    kind = "inspire_piezo"

    def __init__(
        self, layout: TaxelLayout, *, full_scale: float = 4095.0, validate: bool = True
    ) -> None:
        super().__init__(layout, validate=validate)
        if not full_scale > 0:
            raise ValueError(f"full_scale must be > 0, got {full_scale!r}")
        self.full_scale = float(full_scale)
        self._grids: list[tuple[str, int, int]] = []
        for name, (rows, cols, regions) in INSPIRE_GRIDS.items():
            self._add_grid(layout, name, rows, cols, regions)
        self._build_dense()

    def split_flat(self, reading: torch.Tensor) -> dict[str, torch.Tensor]:
        """Split a flat ``[*B, 1062]`` reading into the named ``[*B, rows, cols]`` grids."""
        expected = f"[*B, {INSPIRE_NUM_CELLS}]"
        check_tensor(
            "reading", reading, (INSPIRE_NUM_CELLS,), expected=expected, finite=self.validate
        )
        sizes = [r * c for _, r, c in self._grids]
        parts = reading.split(sizes, dim=-1)
        return {
            name: p.unflatten(-1, (r, c)) for (name, r, c), p in zip(self._grids, parts)
        }  # each [*B, rows, cols]

    def forward(self, reading: torch.Tensor | dict[str, torch.Tensor]) -> torch.Tensor:
        """``reading``: dict name -> ``[*B, rows, cols]`` (every grid) or flat ``[*B, 1062]``."""
        grids = self.split_flat(reading) if isinstance(reading, torch.Tensor) else reading
        missing = [n for n, _, _ in self._grids if n not in grids]
        extra = [n for n in grids if n not in INSPIRE_GRIDS]
        if missing or extra:
            raise ValueError(
                f"Inspire reading: missing grids {missing!r}, unknown grids {extra!r}; expected "
                f"exactly {list(INSPIRE_GRIDS)}"
            )
        batch = None
        cells = []
        for name, rows, cols in self._grids:
            g = grids[name]
            check_tensor(
                f"reading[{name!r}]", g, (rows, cols), expected=f"[*B, {rows}, {cols}]",
                finite=self.validate,
            )  # fmt: skip
            if batch is None:
                batch = g.shape[:-2]
            elif g.shape[:-2] != batch:
                raise ValueError(
                    f"reading[{name!r}]: batch shape {list(g.shape[:-2])} differs from "
                    f"{list(batch)} of the first grid"
                )
            if self.validate:
                check_range(f"reading[{name!r}]", g, 0.0, self.full_scale)
            cells.append(g.flatten(-2))  # [*B, rows * cols]
        return self._project(torch.cat(cells, -1) / self.full_scale)  # [*B, 1062] -> [*B, 351]


class FingertipForceProjector(_Projector):
    """Fingertip 3-axis force sensors (DexBotic-like; ManiSkill's allegro force links) -> taxels.

    Each finger's normal-force magnitude ``F_n = |f . e_normal|`` (``f`` in the fingertip frame)
    is spread over the finger's ``regions`` (default distal segment + tip cap) by a Gaussian
    around the pad centre in their joint uv square: taxel value
    ``(1 - exp(-F_n / force_ref)) * exp(-|uv - centre|^2 / (2 width^2))``. So the taxel nearest
    the centre reads about the saturated force and the total over the finger's taxels is that
    value times the kernel's sum (fixed by the layout); the tangential components are not used.

    Args:
        layout: the taxel layout.

    Keyword Args:
        finger_names: the fingers of the reading's ``n_fingers`` axis, in order (names from
            ``ttp_rl.spaces.taxels.FINGERS``), e.g. ``("index", "middle", "ring", "thumb")`` for
            the allegro hand.
        normal_axis: which of the 3 force components is normal to the pad (0, 1 or 2).
        force_ref: force (N) that maps to ``1 - 1/e``.
        centre: the pad centre ``(u, v)`` in the regions' joint uv square.
        width: kernel width in uv units.
        regions: the segments each fingertip sensor covers.
        validate: check values for NaN/inf and range (one host sync per call).
    """

    kind = "fingertip_3axis"

    def __init__(
        self,
        layout: TaxelLayout,
        *,
        finger_names: tuple[str, ...] | list[str],
        normal_axis: int = 2,
        force_ref: float = 5.0,
        centre: tuple[float, float] = (0.5, 0.5),
        width: float = 0.25,
        regions: tuple[str, ...] = ("distal", "tip"),
        validate: bool = True,
    ) -> None:
        super().__init__(layout, validate=validate)
        finger_names = tuple(finger_names)
        if not finger_names or len(set(finger_names)) != len(finger_names):
            raise ValueError(f"finger_names must be distinct and non-empty, got {finger_names!r}")
        if normal_axis not in (0, 1, 2):
            raise ValueError(f"normal_axis must be 0, 1 or 2, got {normal_axis!r}")
        if not force_ref > 0 or not width > 0:
            raise ValueError(f"force_ref and width must be > 0, got {force_ref!r}, {width!r}")
        self.finger_names = finger_names
        self.normal_axis = normal_axis
        self.force_ref = float(force_ref)
        kernels = torch.zeros(len(finger_names), layout.num_taxels)  # [n_fingers, 351]
        for i, finger in enumerate(finger_names):
            index, uv = group_uv(layout, tuple(f"{finger}_{r}" for r in regions))
            d2 = (uv - torch.tensor(centre, dtype=uv.dtype)).square().sum(-1)  # [n]
            kernels[i, index] = torch.exp(-d2 / (2 * width**2)).float()
            self.coverage[index] = True
        self.register_buffer("kernels", kernels)

    def forward(self, reading: torch.Tensor) -> torch.Tensor:
        """``reading`` float ``[*B, n_fingers, 3]`` (N, fingertip frame) -> ``[*B, 351]``."""
        n = len(self.finger_names)
        expected = f"[*B, {n}, 3] for {self.finger_names}"
        check_tensor("forces", reading, (n, 3), expected=expected, finite=self.validate)
        normal = reading[..., self.normal_axis].abs()  # [*B, n_fingers]
        value = saturate(normal, self.force_ref)  # [*B, n_fingers]
        # fingers' regions are disjoint, so the sum is a per-taxel selection
        return value @ self.kernels.to(value.dtype)  # [*B, 351]


class GripperPadProjector(_GridProjector):
    """Parallel-gripper visuo-tactile pads (DM-Tac-like) -> taxels of one hand.

    The pinch correspondence: pad 0 (the left finger) maps to the thumb's distal segment + tip,
    pad 1 (the right finger) to the index finger's; the other taxels read 0. Indentation depth is
    mapped to [0, 1) by ``1 - exp(-depth / depth_ref)`` before the uv mapping.

    Args:
        layout: the taxel layout.

    Keyword Args:
        pad_shape: ``(H, W)`` of each pad's field; rows along the finger (row 0 at the finger's
            base), columns across.
        depth_ref: indentation (m) that maps to ``1 - 1/e`` (1 mm).
        pad_regions: the regions of pad 0 and pad 1.
        validate: check values for NaN/inf and range (one host sync per call).
    """

    kind = "gripper_gel_pad"

    def __init__(
        self,
        layout: TaxelLayout,
        *,
        pad_shape: tuple[int, int],
        depth_ref: float = 1.0e-3,
        pad_regions: tuple[tuple[str, ...], tuple[str, ...]] = (
            ("thumb_distal", "thumb_tip"),
            ("index_distal", "index_tip"),
        ),
        validate: bool = True,
    ) -> None:
        super().__init__(layout, validate=validate)
        if len(pad_shape) != 2 or min(pad_shape) < 1:
            raise ValueError(f"pad_shape must be (H, W) with H, W >= 1, got {pad_shape!r}")
        if not depth_ref > 0:
            raise ValueError(f"depth_ref must be > 0, got {depth_ref!r}")
        if len(pad_regions) != 2:
            raise ValueError(f"pad_regions must name the regions of 2 pads, got {pad_regions!r}")
        self.pad_shape = (int(pad_shape[0]), int(pad_shape[1]))
        self.depth_ref = float(depth_ref)
        self._grids: list[tuple[str, int, int]] = []
        for k, regions in enumerate(pad_regions):
            self._add_grid(layout, f"pad{k}", *self.pad_shape, regions)
        self._build_dense()

    def forward(self, reading: torch.Tensor) -> torch.Tensor:
        """``reading`` float ``[*B, 2, H, W]`` indentation depth (m, >= 0) -> ``[*B, 351]``."""
        h, w = self.pad_shape
        if self.validate or not (
            type(reading) is torch.Tensor and reading.shape[-3:] == (2, h, w)
        ):  # the shape check, on a plain tensor without the error text's cost
            expected = f"[*B, 2, {h}, {w}]"
            check_tensor("indentation", reading, (2, h, w), expected=expected, finite=self.validate)
        if self.validate:
            check_range("indentation", reading, 0.0, None)
        if _numpy_ready(reading):  # the same values as the torch path, to float rounding
            value = np.expm1(reading.numpy() / -self.depth_ref)  # -saturate(): [*B, 2, H, W]
            return self._project_numpy(value.reshape(*value.shape[:-3], -1), negated=True)
        return self._project(saturate(reading, self.depth_ref).flatten(-3))  # [*B, 2 * H * W]


class NoTactileSensor(_Projector):
    """The projector of an embodiment without touch: ``available`` is False.

    Calling it raises: the caller must set ``TACTILE_AVAILABLE_KEY`` to False for this hand
    instead of writing a reading (zeros would mean "no contact", which is not known).
    """

    kind = "none"
    available = False

    def forward(self, reading: object = None) -> torch.Tensor:
        raise RuntimeError(
            "this embodiment has no tactile sensor (kind 'none'): set TACTILE_AVAILABLE_KEY to "
            "False for the hand instead of projecting a reading"
        )


#: sensor kind -> projector class.
TACTILE_PROJECTORS: dict[str, type[_Projector]] = {
    cls.kind: cls
    for cls in (
        MANOSurfaceProjector,
        InspirePiezoProjector,
        FingertipForceProjector,
        GripperPadProjector,
        CellGridProjector,
        NoTactileSensor,
    )
}


def make_tactile_projector(kind: str, *, layout: TaxelLayout | None = None, **kwargs) -> nn.Module:
    """Build the projector of sensor ``kind`` (a key of :data:`TACTILE_PROJECTORS`).

    Args:
        kind: ``"mano_surface"``, ``"inspire_piezo"``, ``"fingertip_3axis"``,
            ``"gripper_gel_pad"`` or ``"none"``.

    Keyword Args:
        layout: the taxel layout (default: the shipped v1 right-hand layout).
        **kwargs: the class's keyword arguments (e.g. ``finger_names=``, ``pad_shape=``).

    Examples:
        >>> proj = make_tactile_projector("gripper_gel_pad", pad_shape=(16, 12))  # doctest: +SKIP
        >>> proj(torch.zeros(4, 2, 16, 12)).shape  # doctest: +SKIP
        torch.Size([4, 351])
    """
    if kind not in TACTILE_PROJECTORS:
        raise KeyError(
            f"unknown tactile sensor kind {kind!r}; known: {', '.join(TACTILE_PROJECTORS)}"
        )
    if layout is None:
        from ttp_rl.spaces.taxels import load_taxel_layout

        layout = load_taxel_layout()
    return TACTILE_PROJECTORS[kind](layout, **kwargs)


def embodiment_projector(embodiment, *, layout: TaxelLayout | None = None) -> nn.Module:
    """The projector of ``embodiment``'s sensor (an :class:`~ttp_rl.spaces.adapter.Embodiment`),
    built with its ``tactile_options`` (e.g. a ``cell_grid`` sensor's grids)."""
    return make_tactile_projector(embodiment.tactile_sensor, layout=layout,
                                  **dict(embodiment.tactile_options))
