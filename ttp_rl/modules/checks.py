"""Input checks at the policy's tensordict edge: shape and dtype errors that name the key.

Shapes are checked statically (no host sync). Finiteness is checked with ``torch._assert_async``,
which raises at once on a CPU and, on an accelerator, without stalling the host stream.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["InputSpec", "check_inputs", "RequireKeys"]


@dataclass(frozen=True)
class InputSpec:
    """One input: its key, its trailing shape (``None`` = any size, ``-n`` = at most ``n``),
    its dtype class (``"float"``, ``"bool"``, ``"long"``, ``"uint8"``) and whether to require
    finite values."""

    key: NestedKey
    tail: tuple[int | None, ...]
    kind: str
    finite: bool = False

    def describe(self) -> str:
        dims = ", ".join("*" if t is None else (f"<={-t}" if t < 0 else str(t)) for t in self.tail)
        return f"{self.kind} [*B{', ' if dims else ''}{dims}]"


_KINDS = {
    "float": lambda t: t.is_floating_point(),
    "bool": lambda t: t.dtype == torch.bool,
    "long": lambda t: t.dtype in (torch.int64, torch.int32),
    "uint8": lambda t: t.dtype == torch.uint8,
}


def check_inputs(specs: Sequence[InputSpec], values: Sequence[torch.Tensor],
                 *, check_finite: bool = True) -> torch.Size:
    """Check ``values`` against ``specs``; returns the common batch shape ``*B``.

    The batch shape is taken from the first input. Raises ``ValueError`` / ``TypeError`` naming
    the key, the expected shape and what was found.
    """
    batch: torch.Size | None = None
    for spec, value in zip(specs, values, strict=True):
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"key {spec.key!r}: expected a tensor {spec.describe()}, got "
                            f"{type(value).__name__}")
        nt = len(spec.tail)
        shape = value.shape
        if value.ndim < nt:
            raise ValueError(f"key {spec.key!r}: expected {spec.describe()}, got shape {list(shape)}")
        b, tail = shape[: value.ndim - nt], shape[value.ndim - nt:]
        if batch is None:
            batch = b
        ok = b == batch and all(
            t is None or (s <= -t if t < 0 else s == t) for s, t in zip(tail, spec.tail)
        )
        if not ok:
            raise ValueError(
                f"key {spec.key!r}: expected {spec.describe()} with *B = {list(batch)}, got shape "
                f"{list(shape)}"
            )
        if not _KINDS[spec.kind](value):
            raise TypeError(f"key {spec.key!r}: expected dtype {spec.kind}, got {value.dtype}")
        if check_finite and spec.finite:
            torch._assert_async(
                torch.isfinite(value).all(),
                f"key {spec.key!r}: non-finite values (NaN or inf) in {spec.describe()}",
            )
    return batch if batch is not None else torch.Size([])


class RequireKeys(TensorDictModuleBase):
    """First step of a policy: every key of ``specs`` must be present (``KeyError`` naming the key
    and its expected shape otherwise). Reads only; writes nothing."""

    def __init__(self, specs: Sequence[InputSpec]) -> None:
        super().__init__()
        self.specs = list(specs)
        self.in_keys = [s.key for s in self.specs]
        self.out_keys = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        present = set(tensordict.keys(include_nested=True, leaves_only=True))
        for spec in self.specs:
            key = spec.key
            if key not in present and not (isinstance(key, str) and (key,) in present):
                raise KeyError(f"missing key {key!r}: expected {spec.describe()}")
        return tensordict
