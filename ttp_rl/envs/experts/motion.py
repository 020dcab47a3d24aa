"""Small motion helpers the scripted experts share (plain Python floats: one env at a time)."""

from __future__ import annotations

from ttp_rl.envs.contact_forces import close

__all__ = ["close", "step_toward"]


def step_toward(tcp: list[float], goal: list[float], step: float) -> list[float]:
    """A target at most ``step`` (m) from ``tcp`` toward ``goal`` (both ``[3]``)."""
    d = [g - t for g, t in zip(goal, tcp)]
    n = max(1e-9, sum(x * x for x in d) ** 0.5)
    k = min(1.0, step / n)
    return [t + k * x for t, x in zip(tcp, d)]
