"""Taxel fields from contact pressure: visuo-tactile gel pads and piezoresistive cell arrays.

A rigid-body simulator reports a few contact points per touching pair; the sensor
(:mod:`ttp_rl.envs.tactile_sensor`) turns them into a *contact pressure map* on the pad grid
(the normal force of each contact spread over the taxels its geometry overlaps: for a box,
:func:`box_patch_weights`). The modules here turn that map into what the real sensor reads:

- :class:`GelPadModel` (visuo-tactile gel pads, e.g. DM-Tac, TACTO-style): the elastic layer
  spreads the load (a normalised Gaussian blur of width ``sigma``) and indents as a Winkler
  foundation, ``d = p * thickness / young_modulus`` (m), saturating at ``max_depth`` (the gel
  bottoms out on its backing). TACTO renders the depth from the penetrating geometry; with
  rigid bodies the penetration is not physical, so the depth follows the force (a documented
  deviation from TACTO).
- :class:`PiezoArrayModel` (piezoresistive arrays, e.g. the Inspire hand's): pressure per cell
  (Pa) after a small spread through the skin, saturating at ``max_pressure``.

Both are pure tensor-in / tensor-out modules with configurable Gaussian read-out noise (seeded by
the ``torch.Generator`` passed to ``forward``, so runs are deterministic). Readings are never
negative. Shapes: ``pressure [*B, P, H, W]`` (Pa) -> reading ``[*B, P, H, W]``. ``read`` is the
same map from a numpy pressure map on the CPU (the sensor's per-step path).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

__all__ = [
    "pad_grid",
    "box_patch_weights",
    "box_reach_weights",
    "gaussian_kernel1d",
    "GelPadModel",
    "PiezoArrayModel",
]


def pad_grid(size: tuple[float, float], grid: tuple[int, int]) -> torch.Tensor:
    """Cell centres of a pad of extent ``size = (u, v)`` (m) with ``grid = (H, W)`` cells.

    Rows (``H``) run along ``v``, columns (``W``) along ``u``; the pad centre is the origin.

    Returns:
        float ``[H * W, 2]``: ``(u, v)`` of each cell, row-major.
    """
    (su, sv), (h, w) = size, grid
    if h < 1 or w < 1 or su <= 0 or sv <= 0:
        raise ValueError(f"pad size {size!r} must be positive and grid {grid!r} at least 1x1")
    u = (torch.arange(w, dtype=torch.float64) + 0.5) / w * su - su / 2  # [W]
    v = (torch.arange(h, dtype=torch.float64) + 0.5) / h * sv - sv / 2  # [H]
    vv, uu = torch.meshgrid(v, u, indexing="ij")  # [H, W] each
    return torch.stack([uu.reshape(-1), vv.reshape(-1)], dim=-1)  # [H*W, 2]


def box_patch_weights(
    rel: np.ndarray, half: np.ndarray, taxels: np.ndarray, reach: float
) -> tuple[np.ndarray, list[float]]:
    """How ``K`` boxes pressed on pads load their taxels (numpy, float64).

    A taxel's weight grows linearly from 0 at ``reach`` metres from the box surface to 1 on it
    (more when penetrating): ``max(0, (reach - sdf) / reach)`` with ``sdf`` the taxel's signed
    distance to the box. So a flat face pressed on a pad loads the whole overlap and an edge
    loads a line, as a gel pad images them.

    Args:
        rel: ``[K, 3, 4]`` pad link -> box frame transforms (rotation | translation).
        half: ``[K, 3]`` the boxes' half sizes (m).
        taxels: ``[K, 4, HW]`` homogeneous taxel centres in the link frames, component-major
            (numpy reduces a size-3 last axis slowly).
        reach: ``patch_reach`` (m).

    Returns:
        ``(weights [K, HW], totals)``: the weights and their sums (``K`` floats).
    """
    return box_reach_weights(rel, half[:, :, None] / reach, taxels / reach)


def box_reach_weights(
    rel: np.ndarray, half: np.ndarray, taxels: np.ndarray
) -> tuple[np.ndarray, list[float]]:
    """:func:`box_patch_weights` with the lengths in units of ``reach``: ``half`` ``[K, 3, 1]``
    and ``taxels`` ``[K, 4, HW]`` (the homogeneous row included) divided by it, so the weight
    is ``max(0, 1 - sdf)`` (the per-step form: numpy's per-call cost dominates on these small
    arrays, so every operation is in place and none is spent on units)."""
    q = rel @ taxels  # [K, 3, HW] taxels in the box frames (reach units)
    np.abs(q, out=q)
    q -= half  # [K, 3, HW] per-axis excess over the half size
    inside = np.maximum.reduce(q, 1)  # [K, HW]
    np.minimum(inside, 0.0, out=inside)  # the signed distance inside the box (<= 0)
    np.maximum(q, 0.0, out=q)
    q *= q
    outside = np.add.reduce(q, 1)  # [K, HW]
    np.sqrt(outside, out=outside)  # the distance outside the box (>= 0)
    weights = np.subtract(1.0, inside, out=inside)
    weights -= outside  # 1 - sdf
    np.maximum(weights, 0.0, out=weights)  # [K, HW]
    return weights, np.add.reduce(weights, 1).tolist()


def gaussian_kernel1d(sigma_cells: float) -> torch.Tensor:
    """Normalised 1-D Gaussian ``[2r + 1]`` (``r = ceil(2.5 sigma)``), sigma in cells."""
    r = max(1, math.ceil(2.5 * sigma_cells))
    x = torch.arange(-r, r + 1, dtype=torch.float32)
    k = torch.exp(-0.5 * (x / sigma_cells) ** 2)
    return k / k.sum()


def _band_matrix(kernel: torch.Tensor, n: int) -> torch.Tensor:
    """``[n, n]`` matrix of a centred 1-D convolution with zero padding."""
    r = kernel.numel() // 2
    idx = torch.arange(n)
    offset = idx[None, :] - idx[:, None] + r  # [n, n]
    valid = (offset >= 0) & (offset < kernel.numel())
    return torch.where(valid, kernel[offset.clamp(0, kernel.numel() - 1)], torch.zeros(()))


class _FieldModel(nn.Module):
    def __init__(
        self,
        *,
        size: tuple[float, float],
        grid: tuple[int, int],
        sigma: float,
        scale: float,
        saturation: float,
        noise_std: float,
    ) -> None:
        super().__init__()
        if not sigma >= 0 or not saturation > 0 or not noise_std >= 0:
            raise ValueError(
                f"need sigma >= 0 (got {sigma!r}), saturation > 0 (got {saturation!r}) and "
                f"noise_std >= 0 (got {noise_std!r})"
            )
        pad_grid(size, grid)  # validates
        self.size = (float(size[0]), float(size[1]))
        self.grid = (int(grid[0]), int(grid[1]))
        self.cell_area = self.size[0] * self.size[1] / (self.grid[0] * self.grid[1])
        self.scale, self.saturation, self.noise_std = float(scale), float(saturation), noise_std
        cell_u, cell_v = self.size[0] / self.grid[1], self.size[1] / self.grid[0]
        if sigma > 0:
            kv = _band_matrix(gaussian_kernel1d(sigma / cell_v), self.grid[0])  # [H, H]
            ku = _band_matrix(gaussian_kernel1d(sigma / cell_u), self.grid[1])  # [W, W]
        else:
            kv, ku = torch.eye(self.grid[0]), torch.eye(self.grid[1])
        blur = torch.kron(kv, ku).T.contiguous()  # [HW, HW]: x_flat @ blur = vec(kv X ku^T)
        self.register_buffer("blur", blur * self.scale, persistent=False)
        # the separable factors for :meth:`read` (the sensor's per-step CPU path): a few KB
        # where ``blur`` is HW^2 floats, which the rest of a simulator step evicts from cache
        self._kv_np = (kv * self.scale).numpy()  # [H, H] float32, scaled to the reading's unit
        self._ku_t_np = np.ascontiguousarray(ku.T.numpy())  # [W, W] float32

    def spread(self, pressure: torch.Tensor) -> torch.Tensor:
        """Blur ``[*B, P, H, W]`` by the layer's Gaussian and scale it to the reading's unit
        (zero padding: load spilling past the pad's edge is lost)."""
        flat = pressure.flatten(-2)  # [*B, P, HW]
        return (flat @ self.blur).unflatten(-1, self.grid)  # [*B, P, H, W]

    def forward(
        self, pressure: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Reading ``[*B, P, H, W]`` from the contact pressure map ``[*B, P, H, W]`` (Pa)."""
        if pressure.shape[-2:] != self.grid:
            raise ValueError(
                f"{type(self).__name__}: pressure must be [*B, P, {self.grid[0]}, "
                f"{self.grid[1]}], got {list(pressure.shape)}"
            )
        value = self.spread(pressure)
        if self.noise_std > 0:
            noise = torch.randn(
                value.shape, generator=generator, dtype=value.dtype, device=value.device
            )
            value = value + noise * (self.noise_std * self.saturation)
        return value.clamp(0.0, self.saturation)  # the sensor's physical range

    def read(
        self,
        pressure: np.ndarray,
        generator: torch.Generator | None = None,
        *,
        nonnegative: bool = False,
    ) -> torch.Tensor:
        """:meth:`read_numpy` as a tensor (sharing its memory)."""
        return torch.from_numpy(self.read_numpy(pressure, generator, nonnegative=nonnegative))

    def read_numpy(
        self,
        pressure: np.ndarray,
        generator: torch.Generator | None = None,
        *,
        nonnegative: bool = False,
    ) -> np.ndarray:
        """:meth:`forward` on the CPU from a numpy pressure map: the sensor's per-step path.

        Args:
            pressure: numpy ``[*B, P, H, W]`` (Pa; float32 or float64).
            generator: the noise generator (the same draws as :meth:`forward` with it).
            nonnegative: the caller guarantees ``pressure >= 0`` (or NaN): without noise the
                blur (a non-negative kernel) then keeps it so, and the clamp at 0 is skipped.

        Returns:
            float32 numpy ``[*B, P, H, W]`` (a new array): the same reading as ``forward`` on
            the float32 tensor (up to float32 rounding: the blur is applied as its two 1-D
            factors), without torch's per-operation cost on these small arrays.
        """
        if pressure.ndim < 3 or pressure.shape[-2:] != self.grid:
            raise ValueError(
                f"{type(self).__name__}.read: pressure must be [*B, P, {self.grid[0]}, "
                f"{self.grid[1]}], got {list(pressure.shape)}"
            )
        cells = np.asarray(pressure, np.float32)
        value = self._kv_np @ cells @ self._ku_t_np  # [*B, P, H, W] = kv X ku^T, a new array
        if self.noise_std > 0:
            out = torch.from_numpy(value)  # shares memory with value
            noise = torch.randn(out.shape, generator=generator, dtype=out.dtype)
            out += noise * (self.noise_std * self.saturation)
            nonnegative = False
        if not nonnegative:
            np.maximum(value, 0.0, out=value)  # the sensor's physical range (NaN stays NaN)
        np.minimum(value, self.saturation, out=value)
        return value


class GelPadModel(_FieldModel):
    """Visuo-tactile gel pad: contact pressure map -> indentation depth field (m).

    Keyword Args:
        size: pad extent ``(u, v)`` in metres.
        grid: ``(H, W)`` read-out resolution (rows along ``v``).
        sigma: load spread of the gel (m).
        thickness: gel thickness (m).
        young_modulus: gel stiffness (Pa).
        max_depth: saturation depth (m).
        noise_std: Gaussian read-out noise as a fraction of ``max_depth``.

    Examples:
        >>> model = GelPadModel(size=(0.0175, 0.0185), grid=(16, 12))
        >>> p = torch.zeros(1, 2, 16, 12); p[0, 0, 8, 6] = 2e5
        >>> d = model(p)
        >>> d.shape, bool(d[0, 1].sum() == 0), bool(d[0, 0, 8, 6] > 0)
        (torch.Size([1, 2, 16, 12]), True, True)
    """

    def __init__(
        self,
        *,
        size: tuple[float, float],
        grid: tuple[int, int],
        sigma: float = 1.0e-3,
        thickness: float = 4.0e-3,
        young_modulus: float = 1.0e6,
        max_depth: float = 2.0e-3,
        noise_std: float = 0.0,
    ) -> None:
        if not thickness > 0 or not young_modulus > 0:
            raise ValueError(
                f"thickness {thickness!r} and young_modulus {young_modulus!r} must be positive"
            )
        super().__init__(
            size=size,
            grid=grid,
            sigma=sigma,
            scale=thickness / young_modulus,
            saturation=max_depth,
            noise_std=noise_std,
        )


class PiezoArrayModel(_FieldModel):
    """Piezoresistive cell array: contact pressure map -> pressure per cell (Pa).

    Keyword Args:
        size, grid, sigma, noise_std: as :class:`GelPadModel` (``sigma``: the skin's spread).
        max_pressure: saturation pressure of a cell (Pa).
    """

    def __init__(
        self,
        *,
        size: tuple[float, float],
        grid: tuple[int, int],
        sigma: float = 0.5e-3,
        max_pressure: float = 2.0e5,
        noise_std: float = 0.0,
    ) -> None:
        super().__init__(
            size=size,
            grid=grid,
            sigma=sigma,
            scale=1.0,
            saturation=max_pressure,
            noise_std=noise_std,
        )
