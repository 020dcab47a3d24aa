"""Temporal alignment of multi-rate streams onto a reference timeline (DeskTask-Tac).

The paper's DeskTask-Tac post-processing "uses the first-person camera timeline as a reference to
perform temporal sampling or interpolation on multi-view observations, tactile readings, and hand
states". :func:`align_streams` does exactly that: every stream (its own timestamps and values) is
resampled at the reference timestamps, by ``"nearest"`` sample (discrete or binary signals,
other cameras' frame indices) or ``"linear"`` interpolation (continuous signals: tactile, joint
angles, MANO parameters). Quaternions would need slerp; ttp_rl's rotations are axis-angle and
MANO poses are interpolated per component, as is usual for small steps.

A reference time outside a stream's time range, or farther than ``max_gap`` from the samples it
would use, is never extrapolated: it is marked invalid in the stream's mask, and its value is NaN
(floating streams) or 0 / False (integer and boolean streams).

>>> import torch
>>> ref = torch.tensor([0.0, 0.5, 1.0, 1.5])
>>> tactile = (torch.tensor([0.0, 1.0]), torch.tensor([[0.0], [1.0]]))
>>> out = align_streams(ref, {"tactile": tactile}, method="linear", max_gap=2.0)
>>> out["tactile"].values[:, 0].tolist(), out["tactile"].valid.tolist()
([0.0, 0.5, 1.0, nan], [True, True, True, False])
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch

__all__ = ["AlignedStream", "align_streams", "all_valid"]

_METHODS = ("nearest", "linear")


class AlignedStream(NamedTuple):
    """A stream resampled on the reference timeline.

    Attributes:
        values: ``[T, *F]`` (the stream's dtype; invalid rows are NaN, or 0 for non-float dtypes).
        valid: bool ``[T]``: True where the value is a real sample/interpolation.
    """

    values: torch.Tensor
    valid: torch.Tensor


def _per_stream(option, name: str, default):
    if isinstance(option, Mapping):
        return option.get(name, default)
    return default if option is None else option


def _check_times(t: torch.Tensor, what: str, *, strict: bool) -> torch.Tensor:
    t = torch.as_tensor(t).to(torch.float64)
    if t.ndim != 1 or t.numel() == 0:
        raise ValueError(f"{what}: expected non-empty timestamps [N], got shape {list(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        i = int((~torch.isfinite(t)).nonzero()[0])
        raise ValueError(f"{what}: timestamp {i} is not finite ({float(t[i])!r})")
    d = t.diff()
    bad = (d <= 0) if strict else (d < 0)
    if bool(bad.any()):
        i = int(bad.nonzero()[0])
        raise ValueError(
            f"{what}: timestamps must be {'strictly ' if strict else ''}increasing; "
            f"index {i + 1} has {float(t[i + 1])!r} after {float(t[i])!r}"
        )
    return t


def align_streams(
    reference_timestamps,
    streams: Mapping[str, tuple[object, object]],
    *,
    method: str | Mapping[str, str] | None = None,
    max_gap: float | Mapping[str, float] | None = None,
) -> dict[str, AlignedStream]:
    """Resample every stream at the reference timestamps.

    Args:
        reference_timestamps: float ``[T]`` seconds, non-decreasing (e.g. the egocentric camera's).
        streams: name -> ``(timestamps [N], values [N, *F])``, timestamps strictly increasing,
            in the same clock as the reference (numpy arrays or tensors).

    Keyword Args:
        method: ``"nearest"`` or ``"linear"``, for all streams or per name (default: linear for
            floating-point values, nearest for integer/bool values).
        max_gap: seconds, for all streams or per name (default: no limit). ``linear``: the two
            samples around the reference time must be at most ``max_gap`` apart (a reference
            time that hits a sample exactly is always valid); ``nearest``: the nearest sample
            must be at most ``max_gap`` away.

    Returns:
        name -> :class:`AlignedStream` ``(values [T, *F], valid [T])``.

    Raises:
        ValueError: bad timestamps (named by stream and index), a length mismatch, an unknown
            method, or linear interpolation of a non-float stream.
    """
    ref = _check_times(reference_timestamps, "reference_timestamps", strict=False)
    out: dict[str, AlignedStream] = {}
    for name, stream in streams.items():
        try:
            ts, values = stream
        except (TypeError, ValueError):
            raise ValueError(f"stream {name!r}: expected a (timestamps, values) pair") from None
        ts = _check_times(ts, f"stream {name!r}", strict=True)
        values = torch.as_tensor(values)
        if values.ndim == 0 or values.shape[0] != ts.shape[0]:
            raise ValueError(
                f"stream {name!r}: {ts.shape[0]} timestamps but values of shape {list(values.shape)}"
            )
        floating = values.is_floating_point()
        how = _per_stream(method, name, "linear" if floating else "nearest")
        if how not in _METHODS:
            raise ValueError(f"stream {name!r}: unknown method {how!r}; expected one of {_METHODS}")
        if how == "linear" and not floating:
            raise ValueError(f"stream {name!r}: linear interpolation needs float values, got {values.dtype}")
        gap = _per_stream(max_gap, name, float("inf"))
        if gap is None or not gap >= 0:
            raise ValueError(f"stream {name!r}: max_gap must be >= 0 seconds, got {gap!r}")
        n = ts.shape[0]
        hi = torch.searchsorted(ts, ref, right=True)  # [T], first sample after ref
        i0 = (hi - 1).clamp(0, n - 1)  # [T]
        i1 = hi.clamp(0, n - 1)  # [T]
        t0, t1 = ts[i0], ts[i1]
        in_range = (ref >= ts[0]) & (ref <= ts[-1])
        if how == "nearest":
            nearest = torch.where((ref - t0).abs() <= (t1 - ref).abs(), i0, i1)
            valid = in_range & ((ref - ts[nearest]).abs() <= gap)
            result = values[nearest]  # [T, *F]
        else:
            exact = (ref == t0) | (ref == t1)
            valid = in_range & (((t1 - t0) <= gap) | exact)
            span = (t1 - t0).clamp(min=1e-300)
            w = torch.where(t1 > t0, (ref - t0) / span, torch.zeros_like(ref))  # [T]
            w = w.to(values.dtype).view(-1, *([1] * (values.ndim - 1)))  # [T, 1, ...]
            result = values[i0] * (1 - w) + values[i1] * w  # [T, *F]
        fill = torch.tensor(float("nan") if floating else 0, dtype=values.dtype)
        mask = valid.view(-1, *([1] * (values.ndim - 1)))
        out[name] = AlignedStream(torch.where(mask, result, fill), valid)
    return out


def all_valid(aligned: Mapping[str, AlignedStream]) -> torch.Tensor:
    """bool ``[T]``: True where every stream is valid (frames to keep when writing an episode)."""
    masks = [a.valid for a in aligned.values()]
    if not masks:
        raise ValueError("no stream given")
    return torch.stack(masks).all(0)
