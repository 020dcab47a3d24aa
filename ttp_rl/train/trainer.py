"""The training loop behind ``recipes/pretrain_bc.py``, reusable from a custom pipeline.

It knows nothing about TTP's internals: it optimises any TorchRL ``LossModule`` whose output holds
``loss_*`` terms (summed, as TorchRL's ``Trainer`` does), over an iterable of TensorDict batches,
with AdamW-style optimisers, a step scheduler, optional bf16 autocast, gradient clipping, periodic
validation, atomic checkpoints and exact resume.

Exact resume: the checkpoint stores model, optimiser, scheduler, step and RNG states; the data
order is a pure function of (seed, step) (:class:`~ttp_rl.train.data_order.ResumableBatchOrder`);
validation runs under ``torch.random.fork_rng`` with its own seed, so it never perturbs the
training stream. With deterministic kernels the parameters after step N of a resumed run equal
those of an uninterrupted one (tested).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from ttp_rl.progress import Progress
from ttp_rl.train.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from ttp_rl.train.distributed import DistInfo, all_reduce_mean

__all__ = ["TrainingDiverged", "TrainResult", "LossForward", "warmup_cosine", "train"]

log = logging.getLogger(__name__)


class TrainingDiverged(RuntimeError):
    """The loss became NaN/inf; the message names the step, the terms and the last good checkpoint."""


@dataclass
class TrainResult:
    """What :func:`train` returns."""

    steps: int
    wall_s: float
    history: list[dict[str, float]] = field(default_factory=list)
    evals: list[dict[str, Any]] = field(default_factory=list)
    last_checkpoint: Path | None = None
    resumed_from: int | None = None


class LossForward(nn.Module):
    """``loss_module(batch)`` -> ``(total, terms)``: the sum of every ``loss_*`` entry, and all
    scalar entries detached. Wrapping this (not the TensorDict-returning loss) in
    ``DistributedDataParallel`` gives DDP a plain tensor output."""

    def __init__(self, loss_module: nn.Module) -> None:
        super().__init__()
        self.loss_module = loss_module

    def forward(self, batch: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = self.loss_module(batch)
        names = [k for k in out.keys() if isinstance(k, str) and k.startswith("loss")]
        if not names:
            raise KeyError(f"the loss module returned no 'loss_*' entry (keys: {list(out.keys())})")
        total = sum(out.get(k) for k in names)
        terms = {
            k: out.get(k).detach().float()
            for k in out.keys()
            if isinstance(k, str) and isinstance(out.get(k), torch.Tensor) and out.get(k).numel() == 1
        }
        return total, terms


def warmup_cosine(
    optimizer: torch.optim.Optimizer, *, total_steps: int, warmup_ratio: float, min_lr_ratio: float = 0.0
) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up over ``warmup_ratio * total_steps`` steps, then cosine decay to
    ``min_lr_ratio`` of the base rate (the paper gives warm-up ratio 0.05; the decay shape is
    Being-H0.5's cosine)."""
    warmup = max(1, round(warmup_ratio * total_steps))

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, total_steps - warmup))
        return min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def _autocast(device: torch.device, dtype: torch.dtype | None):
    if dtype is None or dtype == torch.float32:
        return nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def train(
    *,
    model: nn.Module,
    loss_module: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None,
    batches: Callable[[int], Iterable[TensorDictBase]],
    total_steps: int,
    dist_info: DistInfo | None = None,
    grad_clip: float | None = 1.0,
    autocast_dtype: torch.dtype | None = None,
    run_dir: str | Path | None = None,
    checkpoint_every: int = 0,
    eval_every: int = 0,
    evaluate: Callable[[int], dict[str, Any]] | None = None,
    log_every: int = 10,
    logger: Any = None,
    resume: bool = False,
    extra_tensors: Callable[[], dict[str, torch.Tensor]] | None = None,
    extra_state: dict[str, Any] | None = None,
    check_compatible: Callable[[dict[str, Any]], None] | None = None,
    progress: bool = True,
    ddp: bool | None = None,
    find_unused_parameters: bool = False,
    check_finite_every_step: bool = False,
    eval_on_all_ranks: bool = False,
    accumulate: int = 1,
) -> TrainResult:
    """Optimise ``loss_module`` for ``total_steps`` steps.

    Keyword Args:
        model: the module whose ``state_dict`` is checkpointed (the policy).
        loss_module: a TorchRL ``LossModule`` (or any module) returning a TensorDict of
            ``loss_*`` terms for a batch; it holds ``model``.
        optimizer / scheduler: built by the caller over ``model``'s parameters (the scheduler
            steps once per optimisation step).
        batches: ``batches(start)`` returns an iterable of (micro-)batches that begins at
            batch ``start = step * accumulate`` (see
            :class:`~ttp_rl.train.data_order.ResumableBatchOrder`); it is called once.
        total_steps: optimisation steps of the whole run (a resumed run stops at the same step).
        dist_info: from :func:`~ttp_rl.train.distributed.init_distributed`.
        grad_clip: max global gradient norm (None: no clipping).
        autocast_dtype: ``torch.bfloat16`` for bf16 autocast (the fast path on AMX CPUs and GPUs).
        run_dir: where ``checkpoints/`` go (None: no checkpoints).
        check_finite_every_step: read the loss back every step to stop at the first non-finite
            one (a host sync a step: a debug switch). By default the step keeps a device-side
            record of the first non-finite loss, read only where the host syncs anyway (a logged
            step, an evaluation, a checkpoint, the end); a diverged run raises there, naming that
            step, and saves nothing after it.
        eval_on_all_ranks: call ``evaluate`` on every rank (it scores its share of the
            batches and all-reduces, e.g. :func:`ttp_rl.eval.pretrain.evaluate_pretraining`'s
            ``rank`` / ``world_size``), so no rank waits at the next collective while rank 0
            validates; False: rank 0 alone.
        checkpoint_every: steps between checkpoints (0: only the final one).
        eval_every / evaluate: ``evaluate(step)`` is called at step 0 (fresh runs only), every
            ``eval_every`` steps and at the end, on the main rank; its dict goes to the logger.
        log_every: steps between scalar logs (``logger.log_scalar(name, value, step)``).
        resume: continue from ``run_dir/checkpoints/latest`` if it exists.
        extra_tensors: tensors saved with every checkpoint (e.g. normaliser statistics).
        extra_state: JSON-able state saved with every checkpoint (e.g. the config).
        check_compatible: called with a checkpoint's saved ``extra_state`` before resuming;
            raises if the checkpoint does not fit this run.
        progress: report progress (main rank only): a bar on a terminal, a log line every
            few seconds otherwise (:class:`ttp_rl.progress.Progress`).
        ddp: wrap in ``DistributedDataParallel`` (default: when ``dist_info.distributed``).
        find_unused_parameters: passed to DDP.
        accumulate: micro-batches per optimisation step (gradient accumulation: the paper's
            equivalent batch of 128 from smaller ones). Each micro-batch's loss is divided by
            ``accumulate`` before its backward, so for a loss that is a mean over equal-sized
            micro-batches the step's gradient is that of their union; under DDP the gradients
            are all-reduced once, at the last micro-batch (``no_sync`` before it). Steps,
            scheduler, clipping, logs and checkpoints count optimisation steps.
    """
    if not (isinstance(accumulate, int) and accumulate >= 1):
        raise ValueError(f"train: accumulate must be an int >= 1, got {accumulate!r}")
    t0 = time.perf_counter()
    dist_info = dist_info if dist_info is not None else DistInfo()
    device = dist_info.device
    ckpt_root = Path(run_dir) / "checkpoints" if run_dir is not None else None
    result = TrainResult(steps=0, wall_s=0.0)
    step = 0
    if resume and ckpt_root is not None and latest_checkpoint(ckpt_root) is not None:
        ck = load_checkpoint(ckpt_root, restore_rng=True)
        saved = ck.state.get("extra_state", {})
        if check_compatible is not None:
            check_compatible(saved)
        from ttp_rl.modules.legacy import is_legacy_state_dict

        if is_legacy_state_dict(ck.model):
            raise RuntimeError(
                f"{ck.path}: written before the model was split into components; its optimizer "
                "state cannot follow the new parameters, so the run cannot be resumed. Start a "
                "new run from its weights instead (posttrain init=<run dir>, or "
                "ttp_rl.modules.legacy.upgrade_state_dict)")
        try:
            model.load_state_dict(ck.model)
        except RuntimeError as e:
            raise RuntimeError(f"{ck.path}: checkpoint does not fit this model: {e}") from e
        if ck.optimizer is not None:
            optimizer.load_state_dict(ck.optimizer)
        if scheduler is not None and "scheduler" in ck.state:
            scheduler.load_state_dict(ck.state["scheduler"])
        step = ck.step
        result.resumed_from = step
        result.evals = list(ck.state.get("evals", []))
        result.last_checkpoint = ck.path
        log.info("resumed from %s at step %d", ck.path, step)

    forward = LossForward(loss_module).to(device)
    use_ddp = dist_info.distributed if ddp is None else ddp
    if use_ddp:
        forward = nn.parallel.DistributedDataParallel(
            forward, device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=find_unused_parameters,
        )
    params = [p for g in optimizer.param_groups for p in g["params"]]

    def run_eval(at: int) -> None:
        if evaluate is None or not (dist_info.is_main or eval_on_all_ranks):
            return
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            model.eval()
            metrics = {"step": at, **evaluate(at)}
            model.train()
        result.evals.append(metrics)
        if logger is not None and dist_info.is_main:
            for k, v in metrics.items():
                if isinstance(v, (int, float)) and k != "step":
                    logger.log_scalar(f"val/{k}", float(v), step=at)

    def save(at: int) -> None:
        if ckpt_root is None or not dist_info.is_main:
            return
        state = {
            "extra_state": extra_state or {},
            "evals": result.evals,
            "scheduler": scheduler.state_dict() if scheduler is not None else None,
        }
        result.last_checkpoint = save_checkpoint(
            ckpt_root, step=at, model_state=model.state_dict(),
            optimizer_state=optimizer.state_dict(),
            extra_tensors=extra_tensors() if extra_tensors is not None else None, state=state,
        )

    first_bad = torch.zeros((), dtype=torch.long, device=device)

    def raise_if_diverged(terms, at: int | None = None) -> None:
        """Read the device-side record of the first non-finite loss (a host sync); ``terms``:
        the loss terms of step ``at``, named in the error when that step is the first bad one."""
        bad = int(first_bad)
        if bad:
            where = result.last_checkpoint or "none written yet"
            now = ("" if terms is None or bad != at
                   else ": " + ", ".join(f"{k}={v.item():.4g}" for k, v in terms.items()))
            raise TrainingDiverged(
                f"non-finite loss at step {bad}{now}; the last good checkpoint is {where} "
                f"(nothing was saved after the failure)")

    if step == 0:
        run_eval(0)
    bar = None
    if progress and dist_info.is_main:
        bar = Progress("train", total=total_steps, initial=step, unit="step")
    it: Iterator[TensorDictBase] = iter(batches(step * accumulate))
    model.train()
    window_t, window_n = time.perf_counter(), 0
    # closed also on a diverged loss or an interrupt: no heartbeat outlives the loop
    with bar if bar is not None else nullcontext():
        while step < total_steps:
            optimizer.zero_grad(set_to_none=True)
            summed: dict[str, torch.Tensor] = {}
            for micro in range(accumulate):
                batch = next(it).to(device, non_blocking=True)
                last = micro == accumulate - 1
                sync = nullcontext() if last or not use_ddp else forward.no_sync()
                with sync:
                    with _autocast(device, autocast_dtype):
                        total, terms = forward(batch)
                    # [] long on the device: the first step whose loss was not finite (0: none)
                    first_bad = torch.where((first_bad == 0) & ~torch.isfinite(total.detach()),
                                            step + 1, first_bad)
                    if check_finite_every_step:
                        raise_if_diverged(terms, step + 1)
                    (total / accumulate if accumulate > 1 else total).backward()
                window_n += batch.batch_size[0] * dist_info.world_size
                if accumulate > 1:  # the step's terms: the micro-batches' mean (logged)
                    summed = {k: summed.get(k, 0.0) + v for k, v in terms.items()}
            if accumulate > 1:
                terms = {k: v / accumulate for k, v in summed.items()}
            grad_norm = (
                torch.nn.utils.clip_grad_norm_(params, grad_clip) if grad_clip is not None else None
            )
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            step += 1
            if step % log_every == 0 or step == total_steps:
                raise_if_diverged(terms, step)
                terms = {k: all_reduce_mean(v, dist_info) for k, v in terms.items()}
                now = time.perf_counter()
                row = {"step": step, **{k: v.item() for k, v in terms.items()},
                       "lr": optimizer.param_groups[0]["lr"],
                       "samples_per_s": window_n / max(now - window_t, 1e-9)}
                if grad_norm is not None:
                    row["grad_norm"] = float(grad_norm)
                window_t, window_n = now, 0
                result.history.append(row)
                if logger is not None and dist_info.is_main:
                    for k, v in row.items():
                        if k != "step":
                            logger.log_scalar(f"train/{k}", v, step=step)
                if bar is not None:
                    bar.set_postfix(loss=f"{row.get('loss_action', total.item()):.3f}",
                                    samples_per_s=f"{row['samples_per_s']:.0f}")
            if bar is not None:
                bar.update(1)
            if eval_every and step % eval_every == 0 and step != total_steps:
                raise_if_diverged(terms, step)
                run_eval(step)
            if checkpoint_every and step % checkpoint_every == 0 and step != total_steps:
                raise_if_diverged(terms, step)
                save(step)
    if result.resumed_from != total_steps:
        raise_if_diverged(None)
        run_eval(total_steps)
        save(total_steps)
    result.steps = step
    result.wall_s = time.perf_counter() - t0
    return result
