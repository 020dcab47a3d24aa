"""The one flow-matching sampler: Euler integration from noise (t = 0) to data (t = 1).

:func:`euler_integrate` is the integration loop (exact for a constant velocity);
:class:`FlowSampler` runs it jointly for the action chunk and the tactile chunk of a
:class:`~ttp_rl.modules.TTPPolicy`, over the policy's own components:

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

from collections.abc import Callable, Mapping, Sequence

import torch

from ttp_rl.keys import STATE_KEY, TACTILE_AVAILABLE_KEY, TACTILE_HISTORY_KEY
from ttp_rl.modules.mpg import random_directions
from ttp_rl.spaces.tactile_flow import tactile_from_flow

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


class FlowSampler:
    """Sample an action chunk and a tactile chunk from a :class:`~ttp_rl.modules.TTPPolicy`'s
    components (``policy.sampler``).

    Keyword Args:
        policy: the policy whose components run: its encoders and understanding expert once per
            chunk (:meth:`TTPPolicy.encode`), its experts (and gate) every step.
        num_steps: Euler steps ``N``. use_cache: see module docstring.
        chunk, action_dim, num_hands, num_taxels: output shapes.
        compiled: ``torch.compile`` the query encoding and the per-step velocity (see the module
            docstring).

    :meth:`sample` takes a mapping of the observation keys (flat batch ``B``) and returns
    ``action [B, K, 200]`` (unified, normalised space) and ``tactile [B, K, hands, 351]`` in
    tactile data units (mapped back from flow space, not clipped; ``None`` without tactile
    expert).
    """

    def __init__(self, *, policy, num_steps: int, use_cache: bool = True, chunk: int,
                 action_dim: int, num_hands: int, num_taxels: int,
                 compiled: bool = False) -> None:
        self.policy = policy
        self.num_steps, self.use_cache = num_steps, use_cache
        self.compiled = compiled
        self._compiled: dict[str, Callable] = {}
        self.chunk, self.action_dim = chunk, action_dim
        self.num_hands, self.num_taxels = num_hands, num_taxels

    def _fn(self, name: str) -> Callable:
        """The policy's ``encode`` / ``query`` or its experts' ``velocity`` / ``velocity_packed``,
        compiled if asked."""
        owner = self.policy.experts if name.startswith("velocity") else self.policy
        fn = getattr(owner, name)
        if not self.compiled:
            return fn
        if name not in self._compiled:
            # C++ wrapper: a cached step is a few dozen small kernels, whose Python launch code
            # costs as much as they do (measured here, batch 1: a cached sample 77 -> 65 ms)
            self._compiled[name] = torch.compile(fn, dynamic=False, options={"cpp_wrapper": True})
        return self._compiled[name]

    def sample(self, values: Mapping, *, noise_act: torch.Tensor | None = None,
               noise_tac: torch.Tensor | None = None, use_cache: bool | None = None,
               num_steps: int | None = None):
        """Sample from ``values`` (the observation keys, flat batch ``B``); ``noise_act
        [B, K, 200]`` / ``noise_tac [B, K, hands, 351]`` are drawn if omitted; ``use_cache`` /
        ``num_steps`` override the sampler's settings for this call."""
        experts = self.policy.experts
        use_cache = self.use_cache if use_cache is None else use_cache
        num_steps = self.num_steps if num_steps is None else num_steps
        state = values[STATE_KEY]
        b, dtype, device = state.shape[0], state.dtype, state.device
        tactile = experts.tactile is not None
        if noise_act is None:
            noise_act = torch.randn(b, self.chunk, self.action_dim, dtype=dtype, device=device)
        if tactile and noise_tac is None:
            noise_tac = torch.randn(b, self.chunk, self.num_hands, self.num_taxels, dtype=dtype,
                                    device=device)
        if not tactile:
            noise_tac = None
        directions = None
        gate = getattr(experts.gate, "module", None)
        if hasattr(gate, "num_projections"):  # fixed for the whole chunk
            directions = random_directions(gate.num_projections, gate.dim, device=device, dtype=dtype)
        weights = experts.stacked_weights()
        available = values[TACTILE_AVAILABLE_KEY] if tactile else None
        backbone = getattr(self.policy.understanding, "module", None)  # its tensor module
        if not use_cache and getattr(backbone, "supports_packed", False):
            tokens, mask = self._fn("query")(values)
            velocity_fn = self._fn("velocity_packed")

            def field(**kw):
                return velocity_fn(tokens, mask, backbone.blocks, **kw)
        else:
            # cached: the query once, in-place KV buffers when no autograd graph is recorded;
            # uncached without a packed schedule (InternVL): the query re-encoded every step
            ctx = self._fn("encode")(values) if use_cache else None
            if use_cache and not torch.is_grad_enabled():
                ctx = experts.reserve(ctx)
            velocity_fn = self._fn("velocity")

            def field(**kw):
                return velocity_fn(ctx if use_cache else self._fn("encode")(values), **kw)

        anchors: list = [noise_act, noise_tac]

        def velocity(x, t, step):
            tau = torch.full((b,), t, dtype=dtype, device=device)
            v_act, v_tac, _ = field(x_act=x[0], tau_act=tau, x_tac=x[1], tau_tac=tau,
                                    tactile_available=available, anchor_act=anchors[0],
                                    anchor_tac=anchors[1], directions=directions,
                                    weights=weights)
            # the next step's MPG anchors: this step's clean estimate x1_hat = x_t + (1 - t) v
            anchors[0] = x[0] + (1.0 - t) * v_act
            if v_tac is not None:
                anchors[1] = x[1] + (1.0 - t) * v_tac
            return [v_act, v_tac]

        action, tac = euler_integrate(velocity, [noise_act, noise_tac], num_steps)
        if tac is None:
            return action, None
        residual = experts.tactile_residual
        ref = values[TACTILE_HISTORY_KEY][:, -1] if residual else None  # o_t [B, hands, 351]
        return action, tactile_from_flow(tac, ref)
