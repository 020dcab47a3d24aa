"""A trained TTP policy acting in a ``make_tactile_env`` env.

:func:`make_env_actor` wraps a :class:`~ttp_rl.modules.TTPPolicy` and its normalisers into an
actor that samples a chunk from the policy's observation keys and executes it step by step
(:func:`~ttp_rl.envs.transforms.chunked_policy`, receding horizon with ``replan_interval``).
:func:`mask_tactile` is the tactile-blind input (every hand flagged as having no sensor, its
history zeroed), the same at training and in the env.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttp_rl import keys

__all__ = ["EnvActor", "make_env_actor", "mask_tactile"]


def mask_tactile(td: TensorDictBase) -> TensorDictBase:
    """Tactile-blind input: every hand flagged as having no sensor, the history zeroed (in
    place; ``("observation", "tactile_history")`` ``[*B, L, hands, 351]``)."""
    td.set(keys.TACTILE_AVAILABLE_KEY, torch.zeros_like(td.get(keys.TACTILE_AVAILABLE_KEY)))
    td.set(keys.TACTILE_HISTORY_KEY, torch.zeros_like(td.get(keys.TACTILE_HISTORY_KEY)))
    return td


class EnvActor(TensorDictModuleBase):
    """A trained TTP policy acting in a ``make_tactile_env`` env.

    Reads the policy's observation keys only (the privileged ``("info", ...)`` entries a
    scripted expert uses never reach it), normalises ``("observation", "state")`` ``[*B, 200]``,
    samples, and writes the denormalised unified chunk ``("vla_action", "chunk")``
    ``[*B, K, 200]`` (the ``delta_dims`` were learnt relative to the current state and get it
    added back).

    Args:
        policy: the TTP policy (its ``in_keys`` are the observation keys it reads).

    Keyword Args:
        state_normalizer, action_normalizer: the post-training normalisers
            (:mod:`ttp_rl.data.normalization`).
        tactile: False for the tactile-blind variant (:func:`mask_tactile` on its input).
        autocast_dtype: CPU autocast dtype of the sampling (``None``: fp32).
        delta_dims: bool ``[200]``: the dims learnt relative to the state.
    """

    def __init__(self, policy, *, state_normalizer, action_normalizer, tactile: bool,
                 autocast_dtype: torch.dtype | None,
                 delta_dims: torch.Tensor | None = None) -> None:
        super().__init__()
        self.delta_dims = (torch.zeros(keys.ACTION_DIM, dtype=torch.bool) if delta_dims is None
                           else delta_dims)
        self.policy = policy
        self.state_normalizer, self.action_normalizer = state_normalizer, action_normalizer
        self.tactile, self.autocast_dtype = bool(tactile), autocast_dtype
        self._obs_keys = [k for k in policy.in_keys if k != keys.EMBODIMENT_KEY]
        self.in_keys = [*self._obs_keys, keys.EMBODIMENT_KEY]
        self.out_keys = [keys.ACTION_CHUNK_KEY]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        from ttp_rl.spaces.delta import from_delta

        obs = tensordict.select(*self._obs_keys)
        emb = tensordict.get(keys.EMBODIMENT_KEY)  # [*B]
        state = obs.get(keys.STATE_KEY)  # [*B, 200], raw
        obs.set(keys.STATE_KEY, self.state_normalizer.normalize(state, emb))
        if not self.tactile:
            mask_tactile(obs)
        with torch.autocast("cpu", dtype=self.autocast_dtype,
                            enabled=self.autocast_dtype is not None):
            out = self.policy(obs)
        sample = out.get(keys.ACTION_SAMPLE_KEY).float()  # [*B, K, 200], normalised
        chunk = self.action_normalizer.denormalize(sample, emb)
        tensordict.set(keys.ACTION_CHUNK_KEY, from_delta(chunk, state, self.delta_dims))
        return tensordict


def make_env_actor(policy, *, state_normalizer, action_normalizer, tactile: bool = True,
                   chunk: int, replan_interval: int | None, autocast_dtype=None,
                   delta_dims: torch.Tensor | None = None):
    """``policy`` (a TTPPolicy) + normalisers -> an actor writing the env's unified ``"action"``
    ``[*B, 200]`` one step at a time (TorchRL's MultiStepActorWrapper)."""
    from ttp_rl.envs.transforms import chunked_policy

    actor = EnvActor(policy, state_normalizer=state_normalizer,
                     action_normalizer=action_normalizer, tactile=tactile,
                     autocast_dtype=autocast_dtype, delta_dims=delta_dims)
    return chunked_policy(actor, n_steps=chunk, replan_interval=replan_interval)
