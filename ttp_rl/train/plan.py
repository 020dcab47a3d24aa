"""Memory per GPU of a TTP training run, counted on the meta device: DDP against FSDP2, with and
without activation checkpointing, and the largest per-GPU batch that fits.

    python -m ttp_rl.train.plan model=paper gpus=8 memory_gb=80

Nothing is allocated: the model is built on the meta device and one training forward (the
flow-matching loss on a batch of ``make_fake_batch``) runs there with
``torch.autograd.graph.saved_tensors_hooks`` counting every tensor autograd saves for the
backward (parameters and views of them excluded; a view counts as its base's storage, once). Counted in the compute
precision (bf16: FSDP2's ``param_dtype``, or DDP's autocast), per sample (the forward is linear in
the batch). The checkpointing units are the understanding expert's ``TransformerBlock`` s and the
experts' layers (``MixtureOfTransformers.joint``, one call a layer for both experts at once);
``fully_shard`` wraps those blocks and each ``ExpertLayer``. With checkpointing a run keeps each
unit's input and recomputes one unit at a time, so its activations are the ones saved outside
the units, plus every unit's input, plus the largest unit's own.

The states, for ``P`` parameters over ``N`` GPUs (fp32 master weights and AdamW's two moments):

============================= ===================================================================
DDP (bf16 autocast)           params 4P, grads 4P, AdamW 8P, autocast's bf16 weight copies 2P
FSDP2 (bf16 params, fp32      params 4P/N, grads 4P/N, AdamW 8P/N (sharded); unsharded in flight:
reduce, one unit a shard)     the root's bf16 params (the parameters outside the units), two
                              units' bf16 params (one computing, one prefetched) and one unit's
                              fp32 gradient before its reduce-scatter
============================= ===================================================================

Checked against a real CPU forward of the tiny preset in fp32 (tests/train/test_plan.py): the
per-sample count within 3% (under), the batch-independent part within 14% (over). Not counted:
the allocator's fragmentation, communication buffers beyond those, the CUDA
context (~0.5-1 GB) and the temporaries of single kernels; leave headroom (``headroom_gb``).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import torch

__all__ = ["UNIT_TYPES", "ModelCount", "count_model", "plan_memory", "format_plan", "main"]

#: module types that are one FSDP / checkpointing unit each
UNIT_TYPES = ("TransformerBlock", "ExpertLayer")
GB = 1e9


@dataclass(frozen=True)
class ModelCount:
    """What :func:`count_model` measured: ``params`` (total), ``unit_params`` (the largest unit),
    ``root_params`` (outside every unit), ``units`` (checkpointing units run); bytes saved for
    the backward per sample, ``activations`` (all) and ``activations_checkpointed`` (with one
    checkpoint per unit), and those a forward saves whatever its batch (``fixed``,
    ``fixed_checkpointed``)."""

    params: int
    unit_params: int
    root_params: int
    units: int
    activations: int
    activations_checkpointed: int
    fixed: int
    fixed_checkpointed: int
    dtype: str


def count_model(config, *, dtype: torch.dtype = torch.bfloat16) -> ModelCount:
    """Build ``config``'s policy and loss on the meta device and count (see the module
    docstring): the forward at batch 1 and 2 separates the per-sample activations from those
    that do not grow with the batch (the experts' stacked weights, for one)."""
    from ttp_rl.modules.policy import make_ttp_policy
    from ttp_rl.objectives.flow_matching import FlowMatchingLoss

    with torch.device("meta"):
        policy = make_ttp_policy(config, tokenize=False).to(dtype)
        loss = FlowMatchingLoss(policy)
    unit_param_ids = {id(p) for m in policy.modules() if type(m).__name__ in UNIT_TYPES
                      for p in m.parameters()}
    params = sum(p.numel() for p in policy.parameters())
    root = sum(p.numel() for p in policy.parameters() if id(p) not in unit_param_ids)
    (t1, c1, n), (t2, c2, _) = (_saved_bytes(config, policy, loss, b, dtype) for b in (1, 2))
    unit_params = max((sum(p.numel() for p in m.parameters()) for m in policy.modules()
                       if type(m).__name__ in UNIT_TYPES), default=0)
    # what does not grow with the batch is weight-derived (the experts' stacked weights, which
    # MixtureOfTransformers caches between forwards): checkpointing does not free it
    fixed = 2 * t1 - t2
    return ModelCount(params, unit_params, root, n, activations=t2 - t1,
                      activations_checkpointed=c2 - c1, fixed=fixed,
                      fixed_checkpointed=max(2 * c1 - c2, fixed),
                      dtype=str(dtype).removeprefix("torch."))


def _saved_bytes(config, policy, loss, batch_size: int, dtype) -> tuple[int, int, int]:
    """(bytes saved for the backward, the same with a checkpoint per unit, units) of one loss
    forward at ``batch_size`` on the meta device."""
    from ttp_rl.modules.fake import make_fake_batch

    blocks = [m for m in policy.modules() if type(m).__name__ == "TransformerBlock"]
    mots = [m for m in policy.modules() if type(m).__name__ == "MixtureOfTransformers"]
    batch = make_fake_batch(config, batch_size)
    batch = batch.apply(lambda x: x.to("meta", dtype) if x.is_floating_point() else x.to("meta"))
    saved: dict[int, tuple[torch.Tensor, int, int]] = {}  # id -> (tensor, bytes, unit or -1)
    inputs: dict[int, int] = {}  # unit -> bytes of its tensor inputs
    current = [-1]

    def enter(unit: int, args) -> None:
        current[0] = unit
        size = sum(a.numel() * a.element_size() for a in args if torch.is_tensor(a))
        inputs[unit] = max(inputs.get(unit, 0), size)

    def block_hook(i):
        def hook(module, args, kwargs):
            enter(i, [*args, *kwargs.values()])
        return hook

    def leave(*_):
        current[0] = -1

    class _JointUnit:  # the experts' layer i: MixtureOfTransformers.joint, called once a layer
        def __init__(self, joint):
            self.joint, self.calls = joint, 0

        def __call__(self, *args, **kwargs):
            enter(len(blocks) + self.calls, args[:1])  # the answer tokens; the rest is context
            self.calls += 1
            try:
                return self.joint(*args, **kwargs)
            finally:
                leave()

    def pack(t: torch.Tensor) -> torch.Tensor:
        # a view keeps its base's whole storage alive: count the base, once
        base = t._base if t._base is not None else t
        if not (base.is_leaf and base.requires_grad) and id(base) not in saved:  # a parameter
            saved[id(base)] = (base, base.numel() * base.element_size(), current[0])
        return t

    handles = []
    for i, block in enumerate(blocks):
        handles.append(block.register_forward_pre_hook(block_hook(i), with_kwargs=True))
        handles.append(block.register_forward_hook(leave, with_kwargs=True))
    joints = {id(m): m.joint for m in mots}
    for m in mots:
        m.joint = _JointUnit(m.joint)
    try:
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            loss(batch)
    finally:
        for h in handles:
            h.remove()
        for m in mots:
            m.joint = joints[id(m)]
    own: dict[int, int] = {}
    for _, size, unit in saved.values():
        if unit >= 0:
            own[unit] = own.get(unit, 0) + size
    total = sum(size for _, size, _ in saved.values())
    outside = sum(size for _, size, unit in saved.values() if unit < 0)
    ckpt = outside + sum(inputs.values()) + max(own.values(), default=0)
    return total, ckpt, len(inputs)


def plan_memory(count: ModelCount, *, gpus: int, memory_gb: float, batch_per_gpu: int,
                headroom_gb: float = 4.0) -> list[dict]:
    """Rows (GB per GPU) for DDP and FSDP2, each without and with checkpointing: the states,
    the activations at ``batch_per_gpu``, the total, and the largest batch that fits in
    ``memory_gb - headroom_gb``."""
    if gpus < 1 or batch_per_gpu < 1 or memory_gb <= headroom_gb:
        raise ValueError(f"gpus={gpus}, batch_per_gpu={batch_per_gpu}, memory_gb={memory_gb}, "
                         f"headroom_gb={headroom_gb}: expected >= 1, >= 1 and memory > headroom")
    p, n, u, r = count.params, gpus, count.unit_params, count.root_params
    states = {
        "DDP": {"params": 4 * p, "grads": 4 * p, "optimizer": 8 * p, "in_flight": 2 * p},
        "FSDP2": {"params": 4 * p / n, "grads": 4 * p / n, "optimizer": 8 * p / n,
                  "in_flight": 2 * r + 2 * 2 * u + 4 * u},
    }
    rows = []
    for strategy, s in states.items():
        static = sum(s.values())
        for ckpt in (False, True):
            per_sample = count.activations_checkpointed if ckpt else count.activations
            static_all = static + (count.fixed_checkpointed if ckpt else count.fixed)
            fit = math.floor((memory_gb * GB - headroom_gb * GB - static_all) / per_sample)
            rows.append({
                "strategy": strategy, "checkpointing": ckpt,
                **{k: v / GB for k, v in s.items()},
                "activations": (static_all - static + per_sample * batch_per_gpu) / GB,
                "total": (static_all + per_sample * batch_per_gpu) / GB,
                "largest_batch": max(fit, 0),
            })
    return rows


def format_plan(rows: Sequence[dict], *, count: ModelCount, gpus: int, memory_gb: float,
                batch_per_gpu: int) -> str:
    """A markdown table of :func:`plan_memory`'s rows."""
    head = (f"{count.params / 1e9:.2f} B parameters ({count.units} units, the largest "
            f"{count.unit_params / 1e6:.1f} M, {count.root_params / 1e6:.0f} M outside them); "
            f"activations {count.activations / GB:.2f} GB a sample in {count.dtype}, "
            f"{count.activations_checkpointed / GB:.2f} GB checkpointed; {gpus} GPUs of "
            f"{memory_gb:g} GB, batch {batch_per_gpu} per GPU")
    lines = [head, "", "| strategy | checkpointing | params | grads | optimizer | in flight | "
             "activations | total (GB) | largest batch |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['strategy']} | {'yes' if r['checkpointing'] else 'no'} | "
                     f"{r['params']:.1f} | {r['grads']:.1f} | {r['optimizer']:.1f} | "
                     f"{r['in_flight']:.1f} | {r['activations']:.1f} | {r['total']:.1f} | "
                     f"{r['largest_batch']} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> dict:
    """``python -m ttp_rl.train.plan model=paper gpus=8 memory_gb=80 batch=16``: the table, then
    one JSON line."""
    from ttp_rl.modules.config import get_config

    args = {"model": "paper", "gpus": "8", "memory_gb": "80", "batch": "16", "headroom_gb": "4"}
    for token in sys.argv[1:] if argv is None else argv:
        key, eq, value = token.partition("=")
        if not eq or key not in args:
            raise SystemExit(f"{token!r}: expected key=value with a key among {sorted(args)}")
        args[key] = value
    count = count_model(get_config(args["model"]))
    gpus, mem, batch = int(args["gpus"]), float(args["memory_gb"]), int(args["batch"])
    rows = plan_memory(count, gpus=gpus, memory_gb=mem, batch_per_gpu=batch,
                       headroom_gb=float(args["headroom_gb"]))
    sys.stdout.write(format_plan(rows, count=count, gpus=gpus, memory_gb=mem,
                                 batch_per_gpu=batch))
    out = {"model": args["model"], "count": asdict(count), "gpus": gpus, "memory_gb": mem,
           "batch_per_gpu": batch, "rows": rows}
    sys.stdout.write(json.dumps(out) + "\n")
    return out


if __name__ == "__main__":
    main()
