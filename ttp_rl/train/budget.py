"""Fit a run's number of optimisation steps to a wall-clock budget, from a short measured probe.

The project's machines differ by an order of magnitude in speed: the default pre-training step
takes about 0.45 s in bf16 on a Xeon with AMX and about 5 s in fp32 on an AVX2-only EPYC, so one
fixed step count cannot fit one time budget on both. A recipe given ``time_budget_s`` measures one
training step and one sampling call (:func:`probe_seconds`, under a forked RNG and without an
optimiser step, so the run that follows is the same as without the probe), then
:func:`fit_steps` keeps the configured steps where they fit and otherwise takes fewer, a multiple
of ``multiple`` so that small timing noise rarely changes the answer. The result says what was
measured and why; recipes log it and write :meth:`StepBudget.as_dict` to ``metrics.json``.
"""

from __future__ import annotations

import logging
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch

__all__ = ["StepBudget", "fit_steps", "probe_seconds"]

log = logging.getLogger(__name__)


def probe_seconds(fn: Callable[[], object], *, warmup: int = 1, repeats: int = 2) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after ``warmup`` untimed ones (the
    first call of a compiled function compiles), with torch's CPU RNG state restored after."""
    if repeats < 1 or warmup < 0:
        raise ValueError(f"probe_seconds: repeats must be >= 1 and warmup >= 0, got {repeats}, {warmup}")
    with torch.random.fork_rng(devices=[]):
        for _ in range(warmup):
            fn()
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
    return statistics.median(times)


@dataclass(frozen=True)
class StepBudget:
    """How many steps a run takes, and the evidence (seconds are measured, not assumed)."""

    steps: int
    requested_steps: int
    budget_s: float | None
    elapsed_s: float
    step_s: float
    eval_s: float
    reason: str
    eval_batches: int | None = None  # validation batches per evaluation, when the recipe sized them

    def as_dict(self) -> dict:
        return asdict(self)


def fit_steps(*, max_steps: int, budget_s: float | None, elapsed_s: float, step_s: float,
              eval_s: float, multiple: int = 50, min_steps: int = 50,
              margin: float = 0.05) -> StepBudget:
    """The steps that fit ``budget_s`` seconds of wall time in all.

    Keyword Args:
        max_steps: the configured steps; never exceeded.
        budget_s: the whole run's budget (``None``: no budget, ``max_steps``).
        elapsed_s: seconds already spent (set-up, data, the probe itself).
        step_s: measured seconds per optimisation step.
        eval_s: measured or estimated seconds of every validation still to run.
        multiple / min_steps: a shortened run takes a multiple of ``multiple`` steps, at least
            ``min_steps`` (a budget too small even for those warns and still runs them).
        margin: share of the remaining time kept free (checkpoints, logging, drift).
    """
    if max_steps < 1:
        raise ValueError(f"fit_steps: max_steps must be >= 1, got {max_steps}")
    if budget_s is None:
        return StepBudget(max_steps, max_steps, None, elapsed_s, step_s, eval_s,
                          "no time budget: the configured steps")
    if not (budget_s > 0 and step_s > 0 and math.isfinite(step_s)):
        raise ValueError(f"fit_steps: budget_s and step_s must be positive, got {budget_s}, {step_s}")
    left = (budget_s - elapsed_s - eval_s) * (1.0 - margin)
    fits = int(left // step_s) if left > 0 else 0
    total = elapsed_s + eval_s + max_steps * step_s
    if fits >= max_steps:
        return StepBudget(max_steps, max_steps, budget_s, elapsed_s, step_s, eval_s,
                          f"{max_steps} steps fit the {budget_s:.0f} s budget "
                          f"(about {total:.0f} s in all)")
    steps = max(min(max_steps, min_steps), fits // multiple * multiple)
    reason = (f"{max_steps} steps at {step_s:.2f} s/step would take about {total:.0f} s, over the "
              f"{budget_s:.0f} s budget ({elapsed_s:.0f} s spent, {eval_s:.0f} s of validation to "
              f"come): {steps} steps instead")
    if fits < steps:
        log.warning("time budget %.0f s is too small for even %d steps (%.0f s left at %.2f s/step); "
                    "running %d steps anyway", budget_s, steps, max(left, 0.0), step_s, steps)
        reason += " (the minimum; the budget will be exceeded)"
    return StepBudget(steps, max_steps, budget_s, elapsed_s, step_s, eval_s, reason)
