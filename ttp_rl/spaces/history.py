"""Strided tactile history ``[o_{t-d(L-1)}, ..., o_{t-d}, o_t]`` (paper Eq. "strided tactile history").

The policy conditions on ``L`` past tactile frames taken every ``d`` steps, oldest first (the
paper's pre-training uses ``L = 4``, ``d = 8``). Entries that fall before the start of the episode
are padded by repeating the episode's first frame ``o_0`` and flagged ``True`` in ``is_pad`` (the
same pad convention as torchrl's ``action_is_pad``: True where a step is padding).

Works on one episode (``tactile`` is ``[T, hands, 351]`` and ``t`` indexes it) or on a flat
concatenation of many episodes (then ``episode_start`` gives, for every query, the flat index of
the first frame of its episode). Fully vectorised: one gather for all queries.
"""

from __future__ import annotations

import torch

__all__ = ["strided_history", "history_indices"]


def _as_index_tensor(t: int | torch.Tensor, *, name: str, device: torch.device) -> torch.Tensor:
    if isinstance(t, bool):
        raise TypeError(f"{name} must be an int or a long tensor, got bool {t!r}")
    if isinstance(t, int):
        return torch.tensor(t, dtype=torch.long, device=device)
    if isinstance(t, torch.Tensor):
        if t.dtype.is_floating_point or t.dtype == torch.bool or t.is_complex():
            raise TypeError(f"{name} must be an integer tensor, got dtype {t.dtype}")
        return t.to(device=device, dtype=torch.long)
    raise TypeError(f"{name} must be an int or a long tensor, got {type(t).__name__}")


def history_indices(
    t: int | torch.Tensor,
    *,
    length: int,
    stride: int,
    episode_start: int | torch.Tensor = 0,
    num_frames: int | None = None,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The frame indices of the strided history and its pad flags.

    Args:
        t: current frame index, an ``int`` or a long tensor ``[*N]``.

    Keyword Args:
        length: history length ``L >= 1``.
        stride: temporal stride ``d >= 1``.
        episode_start: index of the first frame of ``t``'s episode: ``int`` or long ``[*N]``
            (broadcast against ``t``). ``0`` for a single episode.
        num_frames: if given, ``t`` must be ``< num_frames`` (checked).
        device: device of the returned tensors (default: ``t``'s, else CPU).

    Returns:
        ``(index, is_pad)``: long ``[*N, L]`` frame indices, oldest first (``index[..., -1] == t``),
        with padded entries pointing at ``episode_start``; bool ``[*N, L]``, True where
        ``t - d * (L - 1 - j) < episode_start``.

    Examples:
        >>> idx, pad = history_indices(5, length=4, stride=2)
        >>> idx.tolist(), pad.tolist()
        ([0, 1, 3, 5], [True, False, False, False])
    """
    if not isinstance(length, int) or isinstance(length, bool) or length < 1:
        raise ValueError(f"length must be an int >= 1, got {length!r}")
    if not isinstance(stride, int) or isinstance(stride, bool) or stride < 1:
        raise ValueError(f"stride must be an int >= 1, got {stride!r}")
    if device is None:
        device = t.device if isinstance(t, torch.Tensor) else torch.device("cpu")
    device = torch.device(device)
    t_ = _as_index_tensor(t, name="t", device=device)
    start = _as_index_tensor(episode_start, name="episode_start", device=device)
    try:
        t_, start = torch.broadcast_tensors(t_, start)
    except RuntimeError:
        raise ValueError(
            f"episode_start shape {list(start.shape)} does not broadcast against t shape "
            f"{list(t_.shape)}"
        ) from None
    if t_.numel():
        if bool((start < 0).any()):
            bad = start[start < 0][0]
            raise ValueError(f"episode_start must be >= 0, got {int(bad)!r}")
        if bool((t_ < start).any()):
            where = (t_ < start).nonzero()[0].tolist()
            raise ValueError(
                f"t must be >= its episode_start; at query {where}: t={int(t_[tuple(where)])!r}, "
                f"episode_start={int(start[tuple(where)])!r}"
            )
        if num_frames is not None and bool((t_ >= num_frames).any()):
            bad = t_[t_ >= num_frames][0]
            raise ValueError(f"t must be < the number of frames {num_frames}, got t={int(bad)!r}")
    offsets = stride * torch.arange(length - 1, -1, -1, device=device)  # [L], d(L-1) ... 0
    index = t_.unsqueeze(-1) - offsets  # [*N, L]
    start_ = start.unsqueeze(-1)  # [*N, 1]
    is_pad = index < start_  # [*N, L]
    index = torch.where(is_pad, start_.expand_as(index), index)
    return index, is_pad


def strided_history(
    tactile: torch.Tensor,
    t: int | torch.Tensor,
    *,
    length: int,
    stride: int,
    episode_start: int | torch.Tensor = 0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gather the strided tactile history ``[o_{t-d(L-1)}, ..., o_{t-d}, o_t]`` (oldest first).

    Entries before the episode start repeat the episode's first frame and are flagged in
    ``is_pad``.

    Args:
        tactile: float ``[T, *F]`` frames of one episode, or of many episodes concatenated (then
            pass ``episode_start``); usually ``*F = (hands, 351)``.
        t: current frame index: ``int`` (output has no query dim) or long tensor ``[*N]``.

    Keyword Args:
        length: history length ``L``.
        stride: temporal stride ``d``.
        episode_start: flat index of the first frame of each query's episode, ``int`` or long
            ``[*N]``; ``0`` (default) for a single episode.

    Returns:
        ``(history, is_pad)``: ``[*N, L, *F]`` (same dtype as ``tactile``) and bool ``[*N, L]``.

    Raises:
        ValueError: ``t`` outside ``[episode_start, T)``, non-positive ``length`` / ``stride``.

    Examples:
        >>> frames = torch.arange(10.0).view(10, 1, 1).expand(10, 2, 351)
        >>> hist, pad = strided_history(frames, torch.tensor([2, 9]), length=4, stride=3)
        >>> hist[..., 0, 0].tolist(), pad.tolist()
        ([[0.0, 0.0, 0.0, 2.0], [0.0, 3.0, 6.0, 9.0]], [[True, True, True, False], [False, False, False, False]])
    """
    if not isinstance(tactile, torch.Tensor) or tactile.ndim < 1:
        raise ValueError(
            "tactile must be a tensor [T, *F] (usually [T, hands, 351]), got "
            f"{type(tactile).__name__} with shape {list(getattr(tactile, 'shape', []))}"
        )
    index, is_pad = history_indices(
        t,
        length=length,
        stride=stride,
        episode_start=episode_start,
        num_frames=tactile.shape[0],
        device=tactile.device,
    )
    history = tactile[index]  # [*N, L, *F]
    return history, is_pad
