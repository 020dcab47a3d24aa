"""Which precision to compute in: bf16 autocast where the hardware does bf16, fp32 elsewhere.

The project's machines are not all one CPU kind. On a Xeon with AMX, bf16 matmuls run several
times faster than fp32; on an AMD EPYC with AVX-512 BF16 (Zen 4) about 3x faster; on a CPU with
AVX2 only, torch *accepts* bf16 autocast but emulates it, about 40x slower than fp32 (measured:
``bmm [2, 1024, 384] x [2, 384, 1152]``, 2 threads, fp32 24 ms, bf16 987 ms). So a default
may not be "bf16 where accepted"; it is chosen from what the hardware does natively:

- CUDA: ``torch.cuda.is_bf16_supported(including_emulation=False)``;
- CPU: AMX-BF16 or AVX512-BF16 (``/proc/cpuinfo``, else torch's own CPU feature checks), and
  oneDNN willing to use it (``ONEDNN_MAX_CPU_ISA`` can cap it).

:func:`resolve_precision` turns a request (``"auto"`` | ``True`` | ``False``, as a recipe's
``train.bf16``) into a :class:`Precision` that carries the choice and why; recipes log it and
write :meth:`Precision.as_dict` to ``metrics.json``. A forced ``True`` without native bf16 is
honoured, with a warning naming the slowdown measured on the spot (:func:`measure_bf16_slowdown`).

``TTP_RL_NATIVE_BF16=0|1`` overrides the hardware answer (tests force the "no native bf16" case
with it on any machine).
"""

from __future__ import annotations

import functools
import logging
import os
import platform
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Any

import torch

__all__ = ["Precision", "cpu_info", "native_bf16", "measure_bf16_slowdown", "resolve_precision"]

log = logging.getLogger(__name__)

ENV_OVERRIDE = "TTP_RL_NATIVE_BF16"


@functools.cache
def _proc_cpuinfo() -> tuple[str | None, frozenset[str]]:
    """The first CPU's model name and flags from ``/proc/cpuinfo`` (``None`` / empty elsewhere)."""
    name, flags = None, frozenset()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if name is None and line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                elif not flags and line.startswith("flags"):
                    flags = frozenset(line.split(":", 1)[1].split())
                if name is not None and flags:
                    break
    except OSError:
        pass
    return name, flags


def _torch_cpu_check(name: str) -> bool | None:
    fn = getattr(torch.cpu, name, None)  # private in torch 2.x; absent in some builds
    try:
        return bool(fn()) if fn is not None else None
    except Exception:  # noqa: BLE001 - a feature probe must never stop a run
        return None


def _onednn_bf16() -> bool:
    """oneDNN's own answer (it honours ``ONEDNN_MAX_CPU_ISA``); True where it cannot be asked."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except Exception:  # noqa: BLE001 - a build without oneDNN: the CPU flags decide
        return True


def cpu_info() -> dict[str, Any]:
    """The CPU this process runs on, as benchmarks and ``metrics.json`` record it: its model name,
    torch's vector capability (``AVX2`` | ``AVX512`` | ...), the bf16 features and torch's threads."""
    name, flags = _proc_cpuinfo()
    if flags:
        amx, avx512_bf16 = "amx_bf16" in flags, "avx512_bf16" in flags
    else:  # no /proc/cpuinfo: torch's own checks
        amx = bool(_torch_cpu_check("_is_amx_tile_supported"))
        avx512_bf16 = bool(_torch_cpu_check("_is_avx512_bf16_supported"))
    return {
        "cpu": name or platform.processor() or platform.machine(),
        "capability": torch.backends.cpu.get_cpu_capability(),
        "amx_bf16": amx,
        "avx512_bf16": avx512_bf16,
        "threads": torch.get_num_threads(),
    }


def native_bf16(device: torch.device | str = "cpu") -> tuple[bool, str]:
    """Whether ``device`` computes bf16 natively, and the evidence in words.

    ``TTP_RL_NATIVE_BF16=0|1`` overrides the answer (the reason then says so)."""
    forced = os.environ.get(ENV_OVERRIDE)
    if forced is not None:
        if forced not in ("0", "1"):
            raise ValueError(f"{ENV_OVERRIDE}={forced!r}: expected 0 or 1 (or unset)")
        return forced == "1", f"{ENV_OVERRIDE}={forced} overrides the hardware check"
    device = torch.device(device)
    if device.type == "cuda":
        idx = device.index if device.index is not None else torch.cuda.current_device()
        name = torch.cuda.get_device_name(idx)
        ok = torch.cuda.is_bf16_supported(including_emulation=False)
        return ok, f"{name}: {'native' if ok else 'no native'} bf16"
    if device.type != "cpu":
        return False, f"device {device.type!r}: bf16 support unknown, fp32 chosen"
    info = cpu_info()
    feature = "AMX-BF16" if info["amx_bf16"] else "AVX512-BF16" if info["avx512_bf16"] else None
    if feature is None:
        return False, (f"{info['cpu']} (capability {info['capability']}): no AMX-BF16 or "
                       "AVX512-BF16, bf16 would be emulated")
    if not _onednn_bf16():  # e.g. ONEDNN_MAX_CPU_ISA=AVX2 keeps oneDNN off the bf16 units
        return False, (f"{info['cpu']}: {feature}, but oneDNN does not use it here (its ISA is "
                       "capped), bf16 would be emulated")
    return True, f"{info['cpu']}: {feature}"


def measure_bf16_slowdown(*, size: int = 256, repeats: int = 3) -> float:
    """bf16 / fp32 time of a ``[size, size] @ [size, size]`` CPU matmul, best of ``repeats``
    (about 40 on an AVX2-only CPU, below 1 where bf16 is native; a few ms to a few tens of ms)."""
    a = torch.randn(size, size)
    b = torch.randn(size, size)

    def best(x: torch.Tensor, y: torch.Tensor) -> float:
        x @ y  # warm-up
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            x @ y
            times.append(time.perf_counter() - t)
        return min(times)

    return best(a.bfloat16(), b.bfloat16()) / max(best(a, b), 1e-9)


@dataclass(frozen=True)
class Precision:
    """A resolved precision: ``dtype`` is the autocast dtype (``None``: plain fp32)."""

    dtype: torch.dtype | None
    requested: str
    native_bf16: bool
    reason: str
    device_type: str = "cpu"
    cpu: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return "bf16" if self.dtype == torch.bfloat16 else "fp32"

    def autocast(self):
        """The autocast context for this precision (a no-op for fp32)."""
        if self.dtype is None:
            return nullcontext()
        return torch.autocast(self.device_type, dtype=self.dtype)

    def as_dict(self) -> dict[str, Any]:
        return {"precision": self.name, "requested": self.requested,
                "native_bf16": self.native_bf16, "reason": self.reason, **self.cpu}


def _request(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    text = str(value).strip().lower()
    if text in ("auto", "true", "false"):
        return text
    raise ValueError(f"bf16={value!r}: expected auto, true or false")


def resolve_precision(request: Any = "auto", *, device: torch.device | str = "cpu") -> Precision:
    """The precision for ``request`` (``"auto"`` | ``True`` | ``False``) on ``device``.

    ``auto`` picks bf16 autocast where bf16 is native (:func:`native_bf16`) and fp32 elsewhere;
    ``true`` always uses bf16 (warning, with a measured slowdown, where it is not native);
    ``false`` always fp32."""
    req = _request(request)
    device = torch.device(device)
    native, evidence = native_bf16(device)
    cpu = cpu_info() if device.type == "cpu" else {}
    if req == "false":
        dtype, reason = None, f"bf16=false requested ({evidence})"
    elif req == "true":
        dtype, reason = torch.bfloat16, f"bf16=true requested ({evidence})"
        if not native:
            slow = measure_bf16_slowdown() if device.type == "cpu" else float("nan")
            log.warning("bf16 forced on %s, which has no native bf16: a bf16 matmul measured %.1fx "
                        "the time of fp32 here; bf16=auto would use fp32", evidence, slow)
            reason += f"; bf16 matmul measured {slow:.1f}x slower than fp32"
    else:
        dtype = torch.bfloat16 if native else None
        reason = f"auto: {evidence} -> {'bf16 autocast' if native else 'fp32'}"
    return Precision(dtype=dtype, requested=req, native_bf16=native, reason=reason,
                     device_type=device.type, cpu=cpu)
