"""Sampling speed of the TTP policy: KV-cached vs. recompute-everything Euler sampling.

Runs the tiny config at batch 1 (``--quick``: fewer repeats), in two modes over the same
weights: eager, and compiled (``FlowSampler(compiled=True)``: the query encoder and the per-step
velocity of both schedules through ``torch.compile``). The schedules are timed interleaved (median of
``--repeats`` rounds) so that load from other processes hits both alike; FLOPs are counted with
``torch.utils.flop_counter`` on the eager code (attention included, see
:func:`_flops.attention_flops`; compilation changes no FLOP). The LAST line printed is one JSON
object: ``steps``, ``ms_cached``, ``ms_uncached``, ``speedup`` (uncached / cached),
``flops_ratio`` (uncached / cached FLOPs), ``efficiency`` (speedup / flops_ratio),
``speedup_paired`` / ``efficiency_paired`` (the median of each round's own uncached / cached
ratio, with its interquartile range ``speedup_paired_iqr``: this shared machine's speed drifts by
20-35% within minutes, which moves the separate medians' ratio by about as much as the 0.8 target's
margin),
``ms_one_forward`` (one training-style forward: encode the query + one velocity) for the
sampler's default, eager mode; the same figures compiled under ``compiled`` (unless
``--no-compile``); the token counts and the FLOPs.

What limits the efficiency: a cached denoising step is 0.48 GFLOP (the 4 expert layers' GEMMs,
with 32 rows per expert at batch 1, and the answer's attention, 64 queries over 357 keys), while
the query encoding and a packed step are large GEMMs (293-357 rows). On this CPU the small GEMMs
reach 120-180 GFLOP/s in place and the small attention about 130, against 190-250 for the packed
step's, and in eager mode about 130 framework-bound ops add some 2.5 ms to a 5-7 ms step.
Compiling removes most of that overhead but speeds up the packed schedule as much; compiling the
whole 10-step loop as one graph (measured, not adopted: 68 s to compile) still leaves a cached
step at about 4 ms, an efficiency of 0.67; inductor's freezing (prepacked weights) changes
nothing (paired efficiency 0.65 against 0.66 without it, one process).

OpenMP's wait policy is left to the environment (recorded as ``omp_wait_policy``). On a busy
machine ``OMP_WAIT_POLICY=PASSIVE`` keeps spinning threads from stealing each other's cores, but
it adds a thread wake-up to every parallel op, which a batch-1 cached step (many small ops) pays
far more than the recompute-everything schedule: measured here on a quiet machine, an eager
cached step takes 15 ms with PASSIVE and 8 ms with the default.

    python benchmarks/bench_sampling.py [--quick] [--no-compile] [--threads 2]
        [--dtype auto|float32|bfloat16]

``--dtype auto`` (the default) casts the model to bf16 where the CPU does bf16 natively (AMX or
AVX512-BF16) and keeps fp32 elsewhere (:func:`ttp_rl.train.precision.resolve_precision`); the
JSON line names the dtype run and the CPU (``machine``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch
from _flops import attention_flops  # benchmarks/_flops.py (the script's folder is on sys.path)
from torch.utils.flop_counter import FlopCounterMode

from ttp_rl.keys import TACTILE_AVAILABLE_KEY
from ttp_rl.modules import FlowSampler, TTPConfig, make_fake_batch, make_ttp_policy
from ttp_rl.train.precision import cpu_info, resolve_precision


def _observation(policy, td, dtype) -> dict:
    """The observation values the sampler reads (``{key: [1, ...]}``), floats in ``dtype``."""
    values = policy.observation_values(td)
    return {k: v.to(dtype) if v.is_floating_point() else v for k, v in values.items()}




def _flops(fn) -> int:
    with FlopCounterMode(display=False, custom_mapping=attention_flops()) as counter:
        fn()
    return counter.get_total_flops()


def _time(fn) -> float:
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) * 1e3


def _measure(sampler, policy, obs, cfg, dtype, repeats: int) -> dict:
    """Timings (median ms) of cached / uncached sampling and one forward, interleaved."""
    noise = torch.randn(1, cfg.chunk, 200, dtype=dtype)
    noise_t = torch.randn(1, cfg.chunk, 2, 351, dtype=dtype)
    tau = torch.full((1,), 0.5, dtype=dtype)

    def cached():
        return sampler.sample(obs, use_cache=True)

    def uncached():
        return sampler.sample(obs, use_cache=False)

    def one_forward():  # the query and one velocity, as in training
        return policy.experts.velocity(policy.encode(obs), x_act=noise, tau_act=tau, x_tac=noise_t,
                                       tau_tac=tau, tactile_available=obs[TACTILE_AVAILABLE_KEY])

    with torch.inference_mode():
        torch.manual_seed(1)
        a_c, _ = cached()  # (compiles, in the compiled mode)
        torch.manual_seed(1)
        a_u, _ = uncached()
        max_diff = (a_c.float() - a_u.float()).abs().max()
        for _ in range(2):  # warm-up
            cached(), uncached(), one_forward()
        t_c, t_u, t_f = [], [], []
        for _ in range(repeats):
            t_c.append(_time(cached))
            t_u.append(_time(uncached))
            t_f.append(_time(one_forward))
    ms_c, ms_u, ms_f = (statistics.median(t) for t in (t_c, t_u, t_f))
    # each round's own ratio (its two samples ran back to back): robust to the machine's drift
    ratios = [u / c for c, u in zip(t_c, t_u, strict=True)]
    q1, _, q3 = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else ratios * 3
    return {"ms_cached": round(ms_c, 2), "ms_uncached": round(ms_u, 2),
            "speedup": round(ms_u / ms_c, 3), "speedup_paired": round(statistics.median(ratios), 3),
            "speedup_paired_iqr": [round(q1, 3), round(q3, 3)], "ms_one_forward": round(ms_f, 2),
            "max_abs_diff": float(max_diff)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--dtype", choices=["auto", "float32", "bfloat16"], default="auto")
    parser.add_argument("--no-compile", dest="compile", action="store_false",
                        help="eager only (default: eager, then compiled)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    repeats = args.repeats or (5 if args.quick else 15)
    cfg = TTPConfig.tiny()
    if args.dtype == "auto":
        args.dtype = "bfloat16" if resolve_precision("auto").dtype is not None else "float32"
    dtype = getattr(torch, args.dtype)
    policy = make_ttp_policy(cfg, tokenize=False).eval()
    policy.to(dtype)
    td = make_fake_batch(cfg, 1, targets=False, generator=torch.Generator().manual_seed(0))
    obs = _observation(policy, td, dtype)
    sampler = policy.sampler
    with torch.inference_mode():
        flops_c = _flops(lambda: sampler.sample(obs, use_cache=True))
        flops_u = _flops(lambda: sampler.sample(obs, use_cache=False))
    ratio = flops_u / flops_c
    modes = {"eager": _measure(sampler, policy, obs, cfg, dtype, repeats)}
    if args.compile:
        compiled = FlowSampler(policy=policy, num_steps=sampler.num_steps, chunk=cfg.chunk,
                               action_dim=200, num_hands=2, num_taxels=351, compiled=True)
        modes["compiled"] = _measure(compiled, policy, obs, cfg, dtype, repeats)
    for name, m in modes.items():
        m["efficiency"] = round(m["speedup"] / ratio, 3)
        m["efficiency_paired"] = round(m["speedup_paired"] / ratio, 3)
        print(json.dumps({"mode": name, **m}))
    result = {
        "config": "tiny", "batch": 1, "dtype": args.dtype, "threads": args.threads,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"), "mode": "eager",
        "steps": sampler.num_steps, **modes["eager"], "flops_ratio": round(ratio, 3),
        "gflops_cached": round(flops_c / 1e9, 3), "gflops_uncached": round(flops_u / 1e9, 3),
        "query_tokens": cfg.num_query_tokens, "answer_tokens": cfg.num_answer_tokens,
        "image_tokens": cfg.num_image_tokens, "repeats": repeats, "machine": cpu_info(),
    }
    if args.compile:
        result["compiled"] = modes["compiled"]
    print(json.dumps(result))


if __name__ == "__main__":
    main()
