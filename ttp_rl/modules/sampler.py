"""The one flow-matching sampler: Euler integration from noise (t = 0) to data (t = 1).

:func:`euler_integrate` is the integration loop (exact for a constant velocity);
:class:`FlowSampler` runs it jointly for the action chunk and the tactile chunk of a
:class:`~ttp_rl.modules.model.TTPModel`:

- ``use_cache=True`` (default, openpi's schedule): the query is encoded once and its per-layer
  keys/values are reused; each step runs only the answer tokens.
- ``use_cache=False`` (Being-H0.5's schedule): every step runs the packed ``[S_Q; S_A]``
  sequence. It gives the same chunk within float tolerance, at several times the cost.

``compiled=True`` runs the query encoder and each denoising step's velocity through
``torch.compile`` with inductor's C++ wrapper (once per schedule and input shape, on first use): a
cached step is a few small matmuls, so on a CPU much of its eager time is per-op overhead, which
compilation fuses away.

MPG anchors at inference (no clean ``x1`` exists): the clean-chunk estimate of the previous step,
``x1_hat = x_t + (1 - t) v_t``; at the first step, the noise itself. The random directions of the
sliced Wasserstein distance are drawn once per chunk and kept for all steps.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import nn

from ttp_rl.modules.model import Observation, TTPModel
from ttp_rl.modules.mpg import random_directions
from ttp_rl.objectives.flow_matching import tactile_from_flow

__all__ = ["euler_integrate", "FlowSampler"]

State = Sequence[torch.Tensor | None]


def euler_integrate(velocity_fn: Callable[[State, float, int], State], x0: State,
                    num_steps: int) -> list[torch.Tensor | None]:
    """Integrate ``dx/dt = velocity_fn(x, t, step)`` from ``t = 0`` to ``1`` in ``num_steps``.

    Args:
        velocity_fn: maps the current states (a sequence, ``None`` entries pass through), the time
            ``t = step / num_steps`` and the step index to one velocity per state.
        x0: the initial states (noise).
        num_steps: ``N``.

    >>> euler_integrate(lambda x, t, i: [torch.ones(2)], [torch.zeros(2)], 4)
    [tensor([1., 1.])]
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps!r}")
    dt = 1.0 / num_steps
    x = list(x0)
    for i in range(num_steps):
        v = velocity_fn(x, i * dt, i)
        x = [None if xi is None else xi + dt * vi for xi, vi in zip(x, v, strict=True)]
    return x


class FlowSampler(nn.Module):
    """Sample an action chunk and a tactile chunk from a :class:`TTPModel`.

    Keyword Args:
        model: the velocity model. num_steps: Euler steps ``N``. use_cache: see module docstring.
        chunk, action_dim, num_hands, num_taxels: output shapes.
        compiled: ``torch.compile`` the query encoder and the per-step velocity (see the module
            docstring).

    Forward args: the :class:`Observation` fields (flat batch ``B``), then optional ``noise_act
    [B, K, 200]`` and ``noise_tac [B, K, hands, 351]`` (drawn if omitted).

    Returns:
        ``action [B, K, 200]`` (unified, normalised space) and ``tactile [B, K, hands, 351]`` in
        tactile data units (mapped back from flow space, not clipped; ``None`` without tactile
        expert).
    """

    def __init__(self, *, model: TTPModel, num_steps: int, use_cache: bool = True, chunk: int,
                 action_dim: int, num_hands: int, num_taxels: int,
                 compiled: bool = False) -> None:
        super().__init__()
        self.model = model
        self.num_steps, self.use_cache = num_steps, use_cache
        self.compiled = compiled
        self._compiled: dict[str, Callable] = {}
        self.chunk, self.action_dim = chunk, action_dim
        self.num_hands, self.num_taxels = num_hands, num_taxels

    def forward(self, images, tokens, tokens_mask, state, state_mask, tactile_history,
                history_is_pad, tactile_available, noise_act: torch.Tensor | None = None,
                noise_tac: torch.Tensor | None = None):
        obs = Observation(images, tokens, tokens_mask, state, state_mask, tactile_history,
                          history_is_pad, tactile_available)
        return self.sample(obs, noise_act=noise_act, noise_tac=noise_tac)

    def _fn(self, name: str) -> Callable:
        """The model's ``encode_query`` / ``velocity`` / ``velocity_packed``, compiled if asked."""
        fn = getattr(self.model, name)
        if not self.compiled:
            return fn
        if name not in self._compiled:
            # C++ wrapper: a cached step is a few dozen small kernels, whose Python launch code
            # costs as much as they do (measured here, batch 1: a cached sample 77 -> 65 ms)
            self._compiled[name] = torch.compile(fn, dynamic=False, options={"cpp_wrapper": True})
        return self._compiled[name]

    def sample(self, obs: Observation, *, noise_act: torch.Tensor | None = None,
               noise_tac: torch.Tensor | None = None, use_cache: bool | None = None,
               num_steps: int | None = None):
        """Like :meth:`forward` with an :class:`Observation`; ``use_cache`` / ``num_steps``
        override the module's settings for this call."""
        model = self.model
        use_cache = self.use_cache if use_cache is None else use_cache
        num_steps = self.num_steps if num_steps is None else num_steps
        b = obs.state.shape[0]
        dtype, device = obs.state.dtype, obs.state.device
        if noise_act is None:
            noise_act = torch.randn(b, self.chunk, self.action_dim, dtype=dtype, device=device)
        if model.tactile_expert and noise_tac is None:
            noise_tac = torch.randn(b, self.chunk, self.num_hands, self.num_taxels, dtype=dtype,
                                    device=device)
        if not model.tactile_expert:
            noise_tac = None
        directions = None
        if model.mpg:
            gate = model.experts.mpg
            directions = random_directions(gate.num_projections, gate.dim, device=device, dtype=dtype)
        # in-place KV buffers when no autograd graph is being recorded, else plain concatenation
        ctx = None
        if use_cache:
            ctx = self._fn("encode_query")(obs, reserve=not torch.is_grad_enabled())
        anchors: list = [noise_act, noise_tac]
        velocity_fn = self._fn("velocity" if use_cache else "velocity_packed")

        def velocity(x, t, step):
            tau = torch.full((b,), t, dtype=dtype, device=device)
            kwargs = dict(anchor_act=anchors[0], anchor_tac=anchors[1], directions=directions)
            if use_cache:
                v_act, v_tac, _ = velocity_fn(ctx, x[0], tau, x[1], tau, obs.tactile_available,
                                              **kwargs)
            else:
                v_act, v_tac, _ = velocity_fn(obs, x[0], tau, x[1], tau, **kwargs)
            # the next step's MPG anchors: this step's clean estimate x1_hat = x_t + (1 - t) v
            anchors[0] = x[0] + (1.0 - t) * v_act
            if v_tac is not None:
                anchors[1] = x[1] + (1.0 - t) * v_tac
            return [v_act, v_tac]

        action, tactile = euler_integrate(velocity, [noise_act, noise_tac], num_steps)
        if tactile is None:
            return action, None
        ref = obs.tactile_history[:, -1] if model.tactile_residual else None  # o_t [B, hands, 351]
        return action, tactile_from_flow(tactile, ref)
