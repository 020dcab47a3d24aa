"""Per-embodiment feature normalisation (the unified state / action vectors, or any ``[..., D]``).

Every mode is an affine map per embodiment ``e`` and dim ``d``: ``y = (x - offset) / scale``
on the dims in the embodiment's mask, identity elsewhere (those dims pass through exactly).

- ``"quantile"`` (Being-H0.5's default): ``[q_low, q_high] -> [-1, 1]`` with the 1 % / 99 %
  quantiles (linear interpolation, as :func:`torch.quantile`).
- ``"min_max"``: ``[min, max] -> [-1, 1]``.
- ``"mean_std"``: ``(x - mean) / std`` (population std).

Values outside the fitted range are NOT clipped (a quantile fit maps the data's extremes beyond
``[-1, 1]``); clip downstream if a consumer needs a bounded range.

A (near-)constant dim, whose fitted scale is ``< eps``, gets ``scale = 1``: it is only centred,
so the constant maps to exactly 0 and back to itself, and nothing blows up. (Being-H0.5 / openpi
add ``eps`` to the denominator instead, which turns a constant into ``-1`` and makes the quantile
map of ``q_high`` slightly less than 1; ttp_rl keeps the endpoints exact.)

Statistics are buffers (``offset``, ``scale`` ``[E, D]``, ``mask`` bool ``[E, D]``, ``fitted``
bool ``[E]``, ``mode_code`` long ``[]``), so ``state_dict()`` is plain tensors and goes through
safetensors (:meth:`Normalizer.to_safetensors` / :meth:`Normalizer.from_safetensors`).

Examples:
    >>> import torch
    >>> x = torch.randn(1000, 200)
    >>> ids = torch.randint(0, 2, (1000,))
    >>> norm = Normalizer.fit(x, embodiment_ids=ids, num_embodiments=2, mode="quantile")
    >>> y = norm.normalize(x[:8], ids[:8])  # [8, 200]
    >>> torch.allclose(norm.denormalize(y, ids[:8]), x[:8], atol=1e-5)
    True
"""

from __future__ import annotations

import logging
from os import PathLike

import torch
from torch import nn

__all__ = ["NORMALIZER_MODES", "Normalizer"]

logger = logging.getLogger(__name__)

#: The modes, in the order of their ``mode_code``.
NORMALIZER_MODES: tuple[str, ...] = ("quantile", "mean_std", "min_max")


def _masked_quantile(x: torch.Tensor, valid: torch.Tensor, q: float) -> torch.Tensor:
    """Per-column quantile of ``x [N, D]`` over the rows where ``valid [N, D]``; ``[D]``.

    Linear interpolation between order statistics (``torch.quantile``'s default); columns with
    no valid entry give NaN. Sorting avoids ``torch.quantile``'s input-size limit.
    """
    n = valid.sum(0)  # [D]
    ordered = torch.where(valid, x, torch.full_like(x, float("inf"))).sort(0).values  # [N, D]
    pos = (n - 1).clamp(min=0).to(x.dtype) * q  # [D]
    lo = pos.floor().long()
    hi = pos.ceil().long()
    a = ordered.gather(0, lo[None]).squeeze(0)  # [D]
    b = ordered.gather(0, hi[None]).squeeze(0)
    out = a + (b - a) * (pos - lo.to(x.dtype))
    return torch.where(n > 0, out, torch.full_like(out, float("nan")))


class Normalizer(nn.Module):
    """Per-embodiment affine normaliser ``y = (x - offset[e]) / scale[e]`` on masked dims.

    Build it with :meth:`fit` (or :meth:`from_safetensors`); the constructor makes an unfitted
    normaliser of the right shapes (what ``load_state_dict`` fills).

    Keyword Args:
        num_embodiments: ``E``, rows of statistics (one per embodiment id).
        dim: ``D``, the feature size (200 for the unified state/action).
        mode: one of :data:`NORMALIZER_MODES` (informational once fitted; kept in the state dict).

    Shapes: ``x [*B, ..., D]`` with ``embodiment_id`` long ``[*B]`` (or an ``int``, or ``None``
    when ``E == 1``); extra dims between ``*B`` and ``D`` (e.g. a chunk axis ``K``) share the
    row of their batch element. ``forward`` is :meth:`normalize`, so the module can be wrapped in
    a :class:`tensordict.nn.TensorDictModule` with
    ``in_keys=[STATE_KEY, EMBODIMENT_KEY]``.
    """

    offset: torch.Tensor
    scale: torch.Tensor
    mask: torch.Tensor
    fitted: torch.Tensor
    mode_code: torch.Tensor

    def __init__(self, *, num_embodiments: int, dim: int, mode: str = "quantile") -> None:
        super().__init__()
        if mode not in NORMALIZER_MODES:
            raise ValueError(
                f"unknown normaliser mode {mode!r}; expected one of {NORMALIZER_MODES}"
            )
        if num_embodiments < 1 or dim < 1:
            raise ValueError(
                f"Normalizer needs num_embodiments >= 1 and dim >= 1, got {num_embodiments!r}, {dim!r}"
            )
        self.register_buffer("offset", torch.zeros(num_embodiments, dim))  # [E, D]
        self.register_buffer("scale", torch.ones(num_embodiments, dim))  # [E, D]
        self.register_buffer("mask", torch.zeros(num_embodiments, dim, dtype=torch.bool))
        self.register_buffer("fitted", torch.zeros(num_embodiments, dtype=torch.bool))  # [E]
        self.register_buffer("mode_code", torch.tensor(NORMALIZER_MODES.index(mode)))

    @property
    def mode(self) -> str:
        return NORMALIZER_MODES[int(self.mode_code)]

    @property
    def num_embodiments(self) -> int:
        return self.offset.shape[0]

    @property
    def dim(self) -> int:
        return self.offset.shape[1]

    def extra_repr(self) -> str:
        return f"num_embodiments={self.num_embodiments}, dim={self.dim}, mode={self.mode!r}"

    # -- fitting ------------------------------------------------------------------------------
    @classmethod
    def fit(
        cls,
        x: torch.Tensor,
        *,
        mask: torch.Tensor | None = None,
        embodiment_ids: torch.Tensor | None = None,
        num_embodiments: int | None = None,
        mode: str = "quantile",
        eps: float = 1e-6,
        quantiles: tuple[float, float] = (0.01, 0.99),
    ) -> Normalizer:
        """Fit statistics from samples ``x [N, D]``.

        Keyword Args:
            mask: bool ``[D]`` or ``[N, D]``: which entries are real data (e.g. the samples'
                state masks). Statistics of a dim use only its masked entries; a dim with no
                masked entry in an embodiment's samples is not normalised for it. ``None``: all.
            embodiment_ids: long ``[N]``, the sample's embodiment; ``None``: one group (id 0).
            num_embodiments: rows ``E`` (default ``max id + 1``); ids absent from ``x`` stay
                unfitted and :meth:`normalize` refuses them.
            mode: one of :data:`NORMALIZER_MODES`.
            eps: scales below ``eps`` (constant dims) are replaced by 1 (centring only).
            quantiles: the ``(low, high)`` levels of ``"quantile"`` mode.
        """
        if mode not in NORMALIZER_MODES:
            raise ValueError(
                f"unknown normaliser mode {mode!r}; expected one of {NORMALIZER_MODES}"
            )
        if not isinstance(x, torch.Tensor) or x.ndim != 2 or not x.is_floating_point():
            got = list(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise ValueError(f"Normalizer.fit: x must be a float tensor [N, D], got {got}")
        n, d = x.shape
        if mask is None:
            valid = torch.ones(n, d, dtype=torch.bool, device=x.device)
        else:
            if mask.dtype != torch.bool or tuple(mask.shape) not in ((d,), (n, d)):
                raise ValueError(
                    f"Normalizer.fit: mask must be bool [{d}] or [{n}, {d}], "
                    f"got {mask.dtype} {list(mask.shape)}"
                )
            valid = mask.expand(n, d)
        if embodiment_ids is None:
            ids = torch.zeros(n, dtype=torch.long, device=x.device)
        else:
            ids = embodiment_ids
            if ids.dtype != torch.long or tuple(ids.shape) != (n,):
                raise ValueError(
                    f"Normalizer.fit: embodiment_ids must be long [{n}], got {ids.dtype} {list(ids.shape)}"
                )
            if n and int(ids.min()) < 0:
                raise ValueError(f"Normalizer.fit: negative embodiment id {int(ids.min())!r}")
        bad = valid & ~torch.isfinite(x)
        if bool(bad.any()):
            i, j = (int(v) for v in bad.nonzero()[0])
            raise ValueError(
                f"Normalizer.fit: non-finite value {float(x[i, j])!r} at sample {i} "
                f"(embodiment id {int(ids[i])}), dim {j}"
            )
        e_count = (
            num_embodiments if num_embodiments is not None else (int(ids.max()) + 1 if n else 1)
        )
        if n and int(ids.max()) >= e_count:
            raise ValueError(
                f"Normalizer.fit: embodiment id {int(ids.max())!r} >= num_embodiments {e_count!r}"
            )
        if not 0.0 <= quantiles[0] < quantiles[1] <= 1.0:
            raise ValueError(
                f"Normalizer.fit: quantiles must satisfy 0 <= low < high <= 1, got {quantiles!r}"
            )
        norm = cls(num_embodiments=e_count, dim=d, mode=mode)
        xd = x.detach().double()
        for e in ids.unique().tolist():
            rows = ids == e
            xe, ve = xd[rows], valid[rows]  # [N_e, D]
            offset, scale = cls._stats(xe, ve, mode, quantiles)
            has = ve.any(0)  # [D]
            scale = torch.where(scale < eps, torch.ones_like(scale), scale)
            norm.offset[e] = torch.where(has, offset, 0.0).float()
            norm.scale[e] = torch.where(has, scale, 1.0).float()
            norm.mask[e] = has
            norm.fitted[e] = True
            logger.debug("fitted %s stats for embodiment %d on %d samples", mode, e, xe.shape[0])
        return norm

    @staticmethod
    def _stats(
        x: torch.Tensor, valid: torch.Tensor, mode: str, quantiles: tuple[float, float]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(offset [D], scale [D])`` of ``x [N, D]`` over its ``valid`` entries."""
        if mode == "mean_std":
            count = valid.sum(0).clamp(min=1)
            mean = torch.where(valid, x, 0.0).sum(0) / count
            var = torch.where(valid, (x - mean) ** 2, 0.0).sum(0) / count
            return mean, var.sqrt()
        if mode == "min_max":
            low = torch.where(valid, x, float("inf")).amin(0)
            high = torch.where(valid, x, float("-inf")).amax(0)
        else:
            low = _masked_quantile(x, valid, quantiles[0])
            high = _masked_quantile(x, valid, quantiles[1])
        return (low + high) / 2, (high - low) / 2

    # -- applying -----------------------------------------------------------------------------
    def _rows(
        self, x: torch.Tensor, embodiment_id: torch.Tensor | int | None, *, validate: bool
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(offset, scale, mask)`` broadcastable to ``x``."""
        if x.ndim == 0 or x.shape[-1] != self.dim or not x.is_floating_point():
            raise ValueError(
                f"Normalizer: expected a float tensor [*B, ..., {self.dim}], got {x.dtype} {list(x.shape)}"
            )
        if embodiment_id is None:
            if self.num_embodiments != 1:
                raise ValueError(
                    f"Normalizer has {self.num_embodiments} embodiments: pass embodiment_id"
                )
            embodiment_id = 0
        if isinstance(embodiment_id, int):
            ids = torch.tensor(embodiment_id, device=x.device)
        else:
            ids = embodiment_id
            if (
                ids.dtype != torch.long
                or tuple(ids.shape) != tuple(x.shape[: ids.ndim])
                or ids.ndim >= x.ndim
            ):
                raise ValueError(
                    f"Normalizer: embodiment_id must be long [*B] with x [*B, ..., {self.dim}]; "
                    f"got embodiment_id {ids.dtype} {list(ids.shape)}, x {list(x.shape)}"
                )
        if validate:
            self._check_ids(ids)
        extra = x.ndim - ids.ndim - 1  # dims between *B and D
        view = (*ids.shape, *([1] * extra), self.dim)
        offset = self.offset[ids].to(x.dtype).reshape(view)  # [*B, 1.., D]
        scale = self.scale[ids].to(x.dtype).reshape(view)
        mask = self.mask[ids].reshape(view)
        return offset, scale, mask

    def _check_ids(self, ids: torch.Tensor) -> None:
        """Raise naming any id out of range or without fitted statistics (reads the ids)."""
        flat = ids.reshape(-1)
        out = (flat < 0) | (flat >= self.num_embodiments)
        if bool(out.any()):
            raise ValueError(
                f"Normalizer: embodiment id(s) {sorted(set(flat[out].tolist()))} out of range "
                f"[0, {self.num_embodiments})"
            )
        missing = ~self.fitted[flat]
        if bool(missing.any()):
            fitted = self.fitted.nonzero().flatten().tolist()
            raise KeyError(
                f"Normalizer: no fitted statistics for embodiment id(s) "
                f"{sorted(set(flat[missing].tolist()))}; fitted ids: {fitted}"
            )

    def normalize(
        self,
        x: torch.Tensor,
        embodiment_id: torch.Tensor | int | None = None,
        *,
        validate: bool = True,
    ) -> torch.Tensor:
        """``x [*B, ..., D]`` -> normalised ``[*B, ..., D]`` (unmasked dims unchanged, no clipping).

        ``validate`` checks the ids (range, fitted); it reads them (a host sync on an
        accelerator): pass ``False`` once the data pipeline guarantees valid ids.
        """
        offset, scale, mask = self._rows(x, embodiment_id, validate=validate)
        return torch.where(mask, (x - offset) / scale, x)

    def denormalize(
        self,
        y: torch.Tensor,
        embodiment_id: torch.Tensor | int | None = None,
        *,
        validate: bool = True,
    ) -> torch.Tensor:
        """Inverse of :meth:`normalize`: ``y [*B, ..., D]`` -> ``[*B, ..., D]``."""
        offset, scale, mask = self._rows(y, embodiment_id, validate=validate)
        return torch.where(mask, y * scale + offset, y)

    def forward(
        self, x: torch.Tensor, embodiment_id: torch.Tensor | int | None = None
    ) -> torch.Tensor:
        """Same as :meth:`normalize` (so the module sits in a ``TensorDictModule``)."""
        return self.normalize(x, embodiment_id)

    # -- persistence --------------------------------------------------------------------------
    def to_safetensors(self, path: str | PathLike) -> None:
        """Write the statistics (the state dict) to a safetensors file."""
        from safetensors.torch import save_file

        tensors = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(tensors, str(path), metadata={"mode": self.mode})

    @classmethod
    def from_safetensors(cls, path: str | PathLike) -> Normalizer:
        """Read a normaliser written by :meth:`to_safetensors` (or ``save_file(state_dict())``)."""
        from safetensors.torch import load_file

        try:
            tensors = load_file(str(path))  # never unpickles
        except Exception as e:  # safetensors raises its own error types
            raise ValueError(f"{str(path)!r}: not a safetensors file ({type(e).__name__}: "
                             f"{e})") from e
        need = ("offset", "scale", "mask", "fitted", "mode_code")
        missing = [k for k in need if k not in tensors]
        if missing:
            raise KeyError(f"{str(path)!r} is not a Normalizer file: missing tensors {missing}")
        e, d = tensors["offset"].shape
        code = int(tensors["mode_code"])
        if not 0 <= code < len(NORMALIZER_MODES):
            raise ValueError(f"{str(path)!r}: unknown normaliser mode_code {code!r}")
        norm = cls(num_embodiments=e, dim=d, mode=NORMALIZER_MODES[code])
        norm.load_state_dict(tensors)
        return norm
