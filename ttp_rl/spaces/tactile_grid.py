"""The grid machinery of the tactile projectors (:mod:`ttp_rl.spaces.tactile_robot`).

Holds the projectors' base class (``_Projector``: ``coverage``, ``available``, ``validate``), the
area-weighted map from a sensor grid to a region's taxels (:func:`grid_to_taxel_weights`) and
``_GridProjector``, the base of the grid sensors' projectors, which holds every grid's map as one
dense matrix and projects through it (torch) or through its sparse runs (numpy, for a
simulator's per-step CPU reading).

Sensor grids map onto taxels through the layout's uv (:func:`~ttp_rl.spaces.taxels.group_uv`):
grid rows run along ``u`` (row 0 at the proximal end: the wrist for the palm, the finger base for
a finger pad), columns along ``v`` (column 0 on the radial / thumb side). Readings in another
orientation must be flipped by the caller. Each taxel takes the area-weighted mean of the cells
its footprint (a square of side ``1 / sqrt(n)`` in the uv square of the ``n`` taxels mapped)
overlaps, so every taxel of a mapped region gets a value.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ttp_rl.spaces.tactile import check_range, check_tensor
from ttp_rl.spaces.taxels import TaxelLayout, group_uv

__all__ = ["grid_to_taxel_weights"]


def grid_to_taxel_weights(
    layout: TaxelLayout, regions: tuple[str, ...], rows: int, cols: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The area-weighted map from a ``rows x cols`` grid on ``regions`` to their taxels.

    Args:
        layout: the taxel layout.
        regions: regions of one group the grid covers (their joint uv square).
        rows, cols: grid size; rows along ``u``, columns along ``v``.

    Returns:
        ``(index, weights)``: long ``[n]`` taxel indices and float ``[n, rows * cols]`` with rows
        summing to 1 (taxel value = ``weights @ cells.flatten()``).
    """
    index, uv = group_uv(layout, regions)  # [n], [n, 2]
    half = 0.5 / math.sqrt(index.numel())
    lo = (uv - half).clamp(0.0, 1.0)  # [n, 2] footprint, clipped to the uv square
    hi = (uv + half).clamp(0.0, 1.0)

    def overlap(a0: torch.Tensor, a1: torch.Tensor, k: int) -> torch.Tensor:
        edges = torch.linspace(0.0, 1.0, k + 1, dtype=uv.dtype)
        return (
            torch.minimum(a1[:, None], edges[None, 1:])
            - torch.maximum(a0[:, None], edges[None, :-1])
        ).clamp_min(0.0)  # [n, k]

    area = (
        overlap(lo[:, 0], hi[:, 0], rows)[:, :, None] * overlap(lo[:, 1], hi[:, 1], cols)[:, None]
    )
    weights = area.reshape(index.numel(), rows * cols)  # [n, rows * cols]
    return index, weights / weights.sum(-1, keepdim=True)


def _numpy_ready(x: torch.Tensor) -> bool:
    """Whether ``x`` can be projected through numpy: a float32 / float64 CPU tensor outside
    autograd and ``torch.compile`` (a simulator's per-step reading)."""
    return (
        x.is_cpu
        and not x.requires_grad
        and x.dtype in (torch.float32, torch.float64)
        and not torch.compiler.is_compiling()
    )


class _Projector(nn.Module):
    """Base: holds ``coverage`` (bool ``[351]``), ``available`` and ``validate`` (check values for
    NaN/inf and range: one host sync per call; shapes are always checked)."""

    available: bool = True
    kind: str = ""

    def __init__(self, layout: TaxelLayout, *, validate: bool = True) -> None:
        super().__init__()
        self.validate = validate
        self.num_taxels = layout.num_taxels
        self.register_buffer("coverage", torch.zeros(layout.num_taxels, dtype=torch.bool))

    def _empty(self, like: torch.Tensor, batch: torch.Size) -> torch.Tensor:
        return like.new_zeros((*batch, self.num_taxels))  # [*B, 351]


class _GridProjector(_Projector):
    """Maps named ``rows x cols`` grids onto their regions' taxels.

    The grids' maps are also held as ONE matrix, ``dense`` float ``[cells, 351]`` (``cells``: all
    grids' cells, flattened row-major and concatenated in the grids' order), so a projection is
    one matmul, ``out = cells @ dense``. Only the span of columns the grids cover enters the
    product (the taxels outside it read 0).
    """

    def _add_grid(self, layout: TaxelLayout, name: str, rows: int, cols: int, regions) -> None:
        index, weights = grid_to_taxel_weights(layout, tuple(regions), rows, cols)
        if bool(self.coverage[index].any()):
            raise ValueError(f"grid {name!r}: regions {regions!r} already mapped by another grid")
        self.coverage[index] = True
        self.register_buffer(f"_index_{len(self._grids)}", index)
        self.register_buffer(f"_weights_{len(self._grids)}", weights.float())
        self._grids.append((name, rows, cols))

    def _build_dense(self) -> None:
        """Build ``dense`` ``[cells, 351]`` from the grids' buffers (call once every grid is
        added; derived from them, so not in the state dict)."""
        blocks = []
        for k, (_, rows, cols) in enumerate(self._grids):
            block = torch.zeros(rows * cols, self.num_taxels)  # [rows * cols, 351]
            block[:, getattr(self, f"_index_{k}")] = getattr(self, f"_weights_{k}").T
            blocks.append(block)
        dense = torch.cat(blocks)  # [cells, 351]
        covered = self.coverage.nonzero()[:, 0]  # [n] taxels some grid maps to
        self._span = (int(covered[0]), int(covered[-1]) + 1)  # [lo, hi): all covered taxels
        self.register_buffer("dense", dense, persistent=False)
        span_dense = dense[:, slice(*self._span)].contiguous()  # [cells, hi - lo]
        self.register_buffer("_span_dense", span_dense, persistent=False)
        # the span's columns as sparse runs for :meth:`_project_numpy`: column j sums
        # cells[rows[starts[j]:starts[j + 1]]] * vals[...] (a column without cells holds one
        # zero entry, so every run is non-empty); a few KB where the dense span is ~100 KB
        mat = span_dense.numpy()  # [cells, hi - lo]
        entries = mat != 0
        entries[0, ~entries.any(0)] = True  # a placeholder (row 0, value 0) per empty column
        nz_col, nz_row = np.nonzero(entries.T)  # sorted by column, then row
        self._sparse_rows = nz_row  # [nnz]
        self._sparse_vals = mat[nz_row, nz_col].copy()  # [nnz] float32
        self._sparse_neg_vals = -self._sparse_vals  # for negated cells
        self._sparse_starts = np.searchsorted(nz_col, np.arange(mat.shape[1]))  # [hi - lo]

    def _project(self, cells: torch.Tensor) -> torch.Tensor:
        """``cells`` ``[*B, cells]`` (every grid's, flattened and concatenated) -> ``[*B, 351]``:
        ``cells @ dense``, on the covered span of columns."""
        if _numpy_ready(cells):
            return self._project_numpy(cells.numpy())
        out = self._empty(cells, cells.shape[:-1])  # [*B, 351]
        out[..., slice(*self._span)] = cells @ self._span_dense.to(cells.dtype)
        return out

    def _project_numpy(self, cells: np.ndarray, *, negated: bool = False) -> torch.Tensor:
        """:meth:`_project` of a float numpy ``[*B, cells]`` (``negated``: of ``-cells``) -> a
        CPU tensor ``[*B, 351]`` of its dtype (a simulator's per-step reading: torch's per-call
        cost dominates on it), through the sparse runs of ``dense``'s covered span."""
        vals = self._sparse_neg_vals if negated else self._sparse_vals  # [nnz] float32
        terms = cells[..., self._sparse_rows]  # [*B, nnz], a new array
        terms *= vals if vals.dtype == terms.dtype else vals.astype(terms.dtype)
        out = np.zeros((*cells.shape[:-1], self.num_taxels), cells.dtype)  # [*B, 351]
        np.add.reduceat(terms, self._sparse_starts, axis=-1, out=out[..., slice(*self._span)])
        return torch.from_numpy(out)


class CellGridProjector(_GridProjector):
    """Any array of pressure cells laid out as named grids on hand regions -> taxels: the
    sensor of an embodiment file (``tactile: {sensor: cell_grid, options: {grids: ...}}``).

    Args:
        layout: the taxel layout.

    Keyword Args:
        grids: name -> ``{"rows": int, "cols": int, "regions": [region, ...]}`` (regions of the
            layout, :data:`~ttp_rl.spaces.taxels.REGION_NAMES`; one group's regions per grid),
            in the order of the flat reading; no two grids may cover the same region.
        full_scale: the raw reading that means full pressure; readings must lie in
            ``[0, full_scale]`` and are divided by it.
        validate: check values for NaN/inf and range (one host sync per call).
    """

    kind = "cell_grid"

    def __init__(self, layout: TaxelLayout, *, grids: dict, full_scale: float = 1.0,
                 validate: bool = True) -> None:
        super().__init__(layout, validate=validate)
        if not isinstance(grids, dict) or not grids:
            raise ValueError(f"cell_grid: grids must be a non-empty mapping name -> {{rows, cols, "
                             f"regions}}, got {grids!r}")
        if not full_scale > 0:
            raise ValueError(f"cell_grid: full_scale must be > 0, got {full_scale!r}")
        self.full_scale = float(full_scale)
        self._grids: list[tuple[str, int, int]] = []
        for name, g in grids.items():
            where = f"cell_grid: grids.{name}"
            if not isinstance(g, dict) or set(g) != {"rows", "cols", "regions"}:
                raise ValueError(f"{where}: expected {{rows, cols, regions}}, got {g!r}")
            rows, cols, regions = g["rows"], g["cols"], g["regions"]
            if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1
                       for v in (rows, cols)):
                raise ValueError(f"{where}: rows and cols must be ints >= 1, got {rows!r}, {cols!r}")
            if isinstance(regions, str) or not regions:
                raise ValueError(f"{where}.regions: expected a non-empty list, got {regions!r}")
            try:
                self._add_grid(layout, name, rows, cols, tuple(regions))
            except (KeyError, ValueError) as e:
                raise ValueError(f"{where}: {e}") from None
        self.num_cells = sum(r * c for _, r, c in self._grids)
        self._build_dense()

    def forward(self, reading: torch.Tensor) -> torch.Tensor:
        """``reading`` ``[*B, num_cells]`` (the grids flattened row-major, in order) ->
        ``[*B, 351]``."""
        check_tensor("reading", reading, (self.num_cells,), expected=f"[*B, {self.num_cells}]",
                     finite=self.validate)
        if self.validate:
            check_range("reading", reading, 0.0, self.full_scale)
        return self._project(reading / self.full_scale)
