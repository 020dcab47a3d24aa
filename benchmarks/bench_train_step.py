"""Training-step throughput of a TTP config (tiny by default), fp32 vs. bf16 autocast.

One step = FlowMatchingLoss forward + backward + AdamW update (``fused=True``: 3.6x faster
than the default on this CPU) on a fixed random batch. FLOPs of
forward + backward are counted with ``torch.utils.flop_counter``; ``achieved_gflops`` = FLOPs /
median step time. ``matmul_gflops`` is a plain matmul at the model's own shapes
(``[batch * query_tokens, width] @ [width, 2 * mlp_hidden]``, the largest GEMM of the model),
measured in the same run in the same dtype, interleaved with the training steps so that load
from other processes hits both alike; ``mfu = achieved / matmul``. By default the model's forward
is compiled with ``torch.compile`` (about 1.4x faster in bf16 here; ``--no-compile`` runs eagerly;
compilation takes a minute or two per precision). OpenMP's wait policy is left to the
environment (recorded as ``omp_wait_policy``; see ``bench_sampling.py``). The LAST line
printed is one JSON object (per-dtype records are printed before it).

What limits the bf16 MFU (the compiled tiny step at batch 16, profiled with ``torch.profiler`` and
inductor's ``cpp.enable_kernel_profile``):

- GEMMs take about 56% of the step and average about 1.1 TFLOP/s, some 45% of the reference
  matmul (2.2-2.5 TFLOP/s on AMX). The weight-gradient GEMMs (a transposed operand, reduction over
  ``batch * N_q = 4688`` rows) reach 0.85-1.05 TFLOP/s; the attention GEMMs, whose inner or outer
  size is the head dim 64, 0.27-0.63.
- Inductor's fused elementwise kernels take about 36%: SwiGLU's SiLU forward and backward on
  ``[4688, 1024]`` (the backward kernel evaluates ``exp`` twice and divides twice per element,
  compute-bound at about 6 cycles per element), softmax forward and backward over the
  ``[96, 293, 293]`` score matrices, RMSNorm forward and backward, the heads' layout copies.
- The fused AdamW update takes about 2.5%.

So even free elementwise work would leave the MFU near 0.45, and 0.3 needs that share halved. A wider
model shifts the balance (GEMM FLOPs grow with the width squared, elementwise work linearly): the
small config (width 768) reaches 0.256. ``max-autotune`` (inductor's AMX GEMM templates) was
measured and gives no gain here (0.19).

Precisions: fp32 always; bf16 autocast only where the CPU does bf16 natively (AMX or
AVX512-BF16, :func:`ttp_rl.train.precision.native_bf16`): emulated bf16 on an AVX2-only CPU is
about 40x slower and would only time the emulation. ``--dtypes float32,bfloat16`` forces both.
Each record's ``mfu`` divides by the matmul peak of the dtype it ran, on the CPU it ran on; the
summary names that CPU (``machine``: model name, torch's capability, bf16 features, threads).

    python benchmarks/bench_train_step.py [--quick] [--batch 16] [--no-compile] [--threads 2]
        [--dtypes auto|float32|float32,bfloat16]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import time

import torch
from _flops import attention_flops  # benchmarks/_flops.py (the script's folder is on sys.path)
from torch.utils.flop_counter import FlopCounterMode

from ttp_rl.modules import get_config, make_fake_batch, make_ttp_policy
from ttp_rl.objectives import FlowMatchingLoss
from ttp_rl.train.precision import cpu_info, native_bf16


class _Setup:
    """One training setup (model, loss, optimizer, batch) in one precision."""

    def __init__(self, dtype_name: str, *, config: str, batch: int, compile_: bool) -> None:
        torch.manual_seed(0)
        self.cfg = cfg = get_config(config)
        self.dtype_name, self.batch = dtype_name, batch
        policy = make_ttp_policy(cfg, tokenize=False, check_finite=False)
        self.loss_module = FlowMatchingLoss(policy)
        self.opt = torch.optim.AdamW(self.loss_module.parameters(), lr=1e-4, weight_decay=1e-5,
                                     fused=True)
        self.data = make_fake_batch(cfg, batch, generator=torch.Generator().manual_seed(0))
        self.bf16 = dtype_name == "bfloat16"
        if compile_:
            policy.velocity_values = torch.compile(policy.velocity_values)
        m, k, n = batch * cfg.num_query_tokens, cfg.width, 2 * cfg.mlp_size
        mm_dtype = torch.bfloat16 if self.bf16 else torch.float32
        self.mm = (torch.randn(m, k, dtype=mm_dtype), torch.randn(k, n, dtype=mm_dtype))
        self.mm_flops = 2 * m * k * n

    def _autocast(self):
        return torch.autocast("cpu", dtype=torch.bfloat16) if self.bf16 else contextlib.nullcontext()

    def step(self) -> None:
        with self._autocast():
            out = self.loss_module(self.data)
            total = out["loss_action"] + out["loss_tactile"]
        self.opt.zero_grad(set_to_none=True)
        total.backward()
        self.opt.step()

    def flops(self) -> int:
        """FLOPs of forward + backward (the optimizer's elementwise update is not counted)."""
        with FlopCounterMode(display=False, custom_mapping=attention_flops()) as counter:
            with self._autocast():
                out = self.loss_module(self.data)
                total = out["loss_action"] + out["loss_tactile"]
            total.backward()
        self.opt.zero_grad(set_to_none=True)
        return counter.get_total_flops()

    def matmul(self) -> None:
        a, b = self.mm
        a @ b


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--config", default="tiny", help="tiny (default) or small")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-compile", dest="compile", action="store_false",
                        help="run eagerly (default: torch.compile the model's forward)")
    parser.add_argument("--dtypes", default="auto",
                        help="comma-separated float32 / bfloat16, or auto (bf16 where native)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    steps = args.steps or (4 if args.quick else 12)
    native = native_bf16("cpu")[0]
    if args.dtypes == "auto":
        names = ["float32"] + (["bfloat16"] if native else [])
    else:
        names = [n.strip() for n in args.dtypes.split(",")]
        bad = [n for n in names if n not in ("float32", "bfloat16")]
        if bad or not names:
            parser.error(f"--dtypes {args.dtypes!r}: expected auto or float32 / bfloat16")
    setups = [_Setup(name, config=args.config, batch=args.batch, compile_=args.compile)
              for name in names]
    flops = {s.dtype_name: s.flops() for s in setups}
    for s in setups:  # warm-up (and compilation)
        for _ in range(2):
            s.step()
            s.matmul()
    times = {s.dtype_name: [] for s in setups}
    mm_times = {s.dtype_name: [] for s in setups}
    for _ in range(steps):  # interleaved, so that load from other processes hits all alike
        for s in setups:
            times[s.dtype_name].append(_timed(s.step))
            mm_times[s.dtype_name] += [_timed(s.matmul) for _ in range(3)]
    records = {}
    for s in setups:
        name = s.dtype_name
        t = statistics.median(times[name])
        achieved = flops[name] / t / 1e9
        matmul = s.mm_flops / statistics.median(mm_times[name]) / 1e9
        records[name] = {
            "dtype": name, "compile": args.compile, "batch": args.batch,
            "ms_per_step": round(t * 1e3, 1), "samples_per_s": round(args.batch / t, 2),
            "gflop_per_step": round(flops[name] / 1e9, 1), "achieved_gflops": round(achieved, 1),
            "matmul_gflops": round(matmul, 1), "mfu": round(achieved / matmul, 3),
        }
        print(json.dumps(records[name]))
    summary = {
        "config": args.config, "threads": args.threads, "batch": args.batch, "steps": steps,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"),
        "samples_per_s": {k: r["samples_per_s"] for k, r in records.items()},
        "achieved_gflops": {k: r["achieved_gflops"] for k, r in records.items()},
        "matmul_gflops": {k: r["matmul_gflops"] for k, r in records.items()},
        "mfu": {k: r["mfu"] for k, r in records.items()},
        "bf16_speedup": (round(records["bfloat16"]["samples_per_s"]
                               / records["float32"]["samples_per_s"], 3)
                         if {"bfloat16", "float32"} <= records.keys() else None),
        "native_bf16": native, "machine": cpu_info(),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
