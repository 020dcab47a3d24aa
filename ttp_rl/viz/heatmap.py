"""Tactile heatmaps on the hand mesh: taxel -> vertex interpolation and a fixed colour map.

- :class:`TaxelInterpolator` (a tensor-in / tensor-out ``nn.Module``): a hand's 351 taxel values
  ``[*B, 351]`` to its 778 mesh vertices ``[*B, 778]``. A covered vertex takes its own taxel's
  value exactly (as :func:`ttp_rl.spaces.tactile.taxels_to_vertices`); an uncovered vertex (back of
  the hand, wrist rim) within ``radius`` of a taxel takes the inverse-distance-weighted mean of its
  ``k`` nearest taxels (distances between rest positions, precomputed once per layout), so the
  heatmap fades smoothly over the layout's border; an uncovered vertex farther than ``radius``
  from every taxel is ``NaN`` ("no sensor there"), drawn in a neutral grey by
  :func:`tactile_colors`.
- :func:`tactile_colors`: values in [0, 1] -> uint8 RGB through a fixed perceptual colour map
  (matplotlib's ``inferno`` table by default). Values outside [0, 1] raise, unless an explicit
  ``vmin`` / ``vmax`` normalisation is asked for; nothing is silently clipped.

>>> import torch
>>> from ttp_rl.hand import load_standin_hand
>>> from ttp_rl.spaces.taxels import load_taxel_layout
>>> interp = TaxelInterpolator.from_layout(load_taxel_layout(side="right"),
...                                        rest_vertices=load_standin_hand("right").v_template)
>>> values = interp(torch.zeros(2, 351))            # [2, 778], NaN far from every taxel
>>> tactile_colors(values).shape
(2, 778, 3)
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import nn

from ttp_rl.spaces.tactile import check_tensor
from ttp_rl.spaces.taxels import TaxelLayout

__all__ = [
    "COLORMAPS",
    "NO_DATA_COLOR",
    "TaxelInterpolator",
    "colormap_table",
    "tactile_colors",
]

#: The colour maps :func:`tactile_colors` accepts (perceptually uniform matplotlib tables).
COLORMAPS: tuple[str, ...] = ("inferno", "viridis", "magma", "plasma", "cividis")
#: uint8 RGB of "no data" (NaN: no sensor on this vertex, or a hand without a tactile sensor).
NO_DATA_COLOR: tuple[int, int, int] = (150, 150, 150)


@functools.lru_cache(maxsize=len(COLORMAPS))
def colormap_table(name: str = "inferno") -> np.ndarray:
    """The 256-entry uint8 RGB table ``[256, 3]`` of matplotlib's colour map ``name``."""
    if name not in COLORMAPS:
        raise ValueError(f"unknown colour map {name!r}; expected one of {COLORMAPS}")
    from matplotlib import colormaps  # lazy: matplotlib costs ~0.3 s to import

    rgba = colormaps[name](np.linspace(0.0, 1.0, 256))  # [256, 4] floats in [0, 1]
    table = np.round(rgba[:, :3] * 255.0).astype(np.uint8)  # [256, 3]
    table.flags.writeable = False
    return table


def tactile_colors(
    values: torch.Tensor | np.ndarray,
    *,
    cmap: str = "inferno",
    vmin: float | None = None,
    vmax: float | None = None,
    name: str = "values",
) -> np.ndarray:
    """Colour tactile values: ``[*S]`` -> uint8 RGB ``[*S, 3]``.

    Args:
        values: float values (e.g. per-vertex ``[*B, 778]`` or a chunk ``[K, 351]``). ``NaN``
            means "no data" and gets :data:`NO_DATA_COLOR`; ``inf`` raises.

    Keyword Args:
        cmap: one of :data:`COLORMAPS`.
        vmin / vmax: explicit normalisation ``(v - vmin) / (vmax - vmin)``; both or neither.
            Without them the values must already lie in [0, 1]. Either way a normalised value
            outside [0, 1] raises ``ValueError`` naming ``name``, the value and its index.
        name: what ``values`` are, for error messages.

    Returns:
        ``np.uint8`` array ``[*S, 3]``.
    """
    if isinstance(values, torch.Tensor):
        values = values.detach().to("cpu", torch.float32).numpy()
    v = np.asarray(values, dtype=np.float32)
    if (vmin is None) != (vmax is None):
        raise ValueError(f"{name}: give both vmin and vmax or neither, got {vmin=!r} {vmax=!r}")
    if vmin is not None:
        if not vmax > vmin:
            raise ValueError(f"{name}: need vmax > vmin, got vmin={vmin!r} vmax={vmax!r}")
        v = (v - np.float32(vmin)) / np.float32(vmax - vmin)
    nan = np.isnan(v)
    bad = ~nan & ((v < 0.0) | (v > 1.0) | ~np.isfinite(v))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        scale = "" if vmin is None else f" after normalising with vmin={vmin!r} vmax={vmax!r}"
        raise ValueError(
            f"{name}: colour-mapped values must be in [0, 1]{scale}, got {float(v[idx])!r} at "
            f"index {list(idx)} (pass vmin/vmax to normalise another range)"
        )
    table = colormap_table(cmap)
    codes = np.rint(np.where(nan, 0.0, v) * 255.0).astype(np.intp)  # [*S]
    out = table[codes]  # [*S, 3]
    if nan.any():
        out[nan] = NO_DATA_COLOR
    return out


class TaxelInterpolator(nn.Module):
    """Taxel values ``[*B, 351]`` -> vertex values ``[*B, V]`` for smooth heatmaps.

    ``out[v] = sum_j weight[v, j] * taxels[index[v, j]]``, with NaN where ``reach[v]`` is False.
    Build it with :meth:`from_layout` (the weights are precomputed once per layout).

    Args:
        index: long ``[V, k]``, taxel indices per vertex.
        weight: float ``[V, k]``, non-negative, each row sums to 1 (rows of unreached vertices
            are ignored).
        reach: bool ``[V]``, False for vertices no taxel reaches (their value is NaN).

    Keyword Args:
        num_taxels: the taxel count the input must have (351).
    """

    def __init__(
        self, index: torch.Tensor, weight: torch.Tensor, reach: torch.Tensor, *, num_taxels: int
    ) -> None:
        super().__init__()
        if index.ndim != 2 or weight.shape != index.shape or reach.shape != index.shape[:1]:
            raise ValueError(
                f"TaxelInterpolator: expected index/weight [V, k] and reach [V], got "
                f"{list(index.shape)}, {list(weight.shape)}, {list(reach.shape)}"
            )
        self.register_buffer("index", index.long())
        self.register_buffer("weight", weight.float())
        self.register_buffer("reach", reach.bool())
        if index.numel() and not (0 <= int(index.min()) and int(index.max()) < num_taxels):
            raise ValueError(f"TaxelInterpolator: index values must be in [0, {num_taxels})")
        self.num_taxels = int(num_taxels)

    @classmethod
    def from_layout(
        cls,
        layout: TaxelLayout,
        *,
        rest_vertices: torch.Tensor,
        k: int = 4,
        power: float = 2.0,
        radius: float = 0.008,
    ) -> TaxelInterpolator:
        """Precompute the weights of ``layout`` on the rest mesh it was built on.

        Args:
            layout: the taxel layout (its ``vertex_to_taxel``, ``rest_position``).

        Keyword Args:
            rest_vertices: float ``[V, 3]``, the rest mesh of ``layout.hand_name`` (e.g.
                ``load_standin_hand(side).v_template``), in m.
            k: nearest taxels averaged for an uncovered vertex.
            power: inverse-distance exponent (weights ``1 / d**power``).
            radius: an uncovered vertex farther than this (m) from every taxel stays NaN. Small
                (8 mm) so that palm taxels do not light up the back of the hand through it.
        """
        nv, nt = layout.num_vertices, layout.num_taxels
        check_tensor("rest_vertices", rest_vertices, (3,), expected=f"[{nv}, 3]")
        if rest_vertices.shape != (nv, 3):
            raise ValueError(
                f"rest_vertices: expected shape [{nv}, 3] (the mesh of layout "
                f"{layout.hand_name!r}), got {list(rest_vertices.shape)}"
            )
        if not (1 <= k <= nt and power > 0 and radius >= 0):
            raise ValueError(f"need 1 <= k <= {nt}, power > 0, radius >= 0; got {k=}, {power=}, {radius=}")
        v2t = layout.vertex_to_taxel
        dist = torch.cdist(rest_vertices.double(), layout.rest_position.double())  # [V, 351]
        d, idx = dist.topk(k, dim=-1, largest=False)  # [V, k]
        w = 1.0 / d.clamp_min(1e-6).pow(power)  # [V, k]
        w = torch.where(d <= radius, w, torch.zeros_like(w))
        covered = v2t >= 0
        # a covered vertex takes its own taxel exactly
        idx = torch.where(covered[:, None], v2t.clamp_min(0)[:, None].expand(-1, k), idx)
        own = torch.zeros_like(w)
        own[:, 0] = 1.0
        w = torch.where(covered[:, None], own, w)
        reach = w.sum(-1) > 0
        w = w / w.sum(-1, keepdim=True).clamp_min(1e-30)
        return cls(idx, w, reach, num_taxels=nt)

    def forward(self, taxels: torch.Tensor) -> torch.Tensor:
        """Args: taxels ``[*B, 351]``. Returns: ``[*B, V]`` (NaN on unreached vertices)."""
        if taxels.shape[-1:] != (self.num_taxels,):
            raise ValueError(
                f"TaxelInterpolator: taxels must be [*B, {self.num_taxels}], got {list(taxels.shape)}"
            )
        gathered = taxels[..., self.index.to(taxels.device)]  # [*B, V, k]
        out = (gathered * self.weight.to(taxels.device, taxels.dtype)).sum(-1)  # [*B, V]
        return out.masked_fill(~self.reach.to(taxels.device), float("nan"))
