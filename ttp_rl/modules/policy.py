"""``make_ttp_policy``: the TTP model bound to ttp_rl's keys, as a TensorDictSequential.

The policy (``policy(td)``) samples: it reads the observation keys and writes
``("vla_action", "sample")`` ``[*B, K, 200]`` and ``("vla_tactile", "sample")``
``[*B, K, hands, 351]`` (tactile data units, not clipped), and optionally the embodiment's native
action. ``policy.velocity_module`` is the training-time velocity field the loss calls: it reads the
observation, the noisy chunks and flow times written by
:class:`~ttp_rl.objectives.FlowMatchingLoss`, the chunk pad mask and (with MPG) the clean chunks
as noise-free anchors, and writes the velocities. Both share one :class:`TTPModel`
(``policy.model``).

>>> import torch
>>> from ttp_rl.modules import TTPConfig, make_ttp_policy, make_fake_batch
>>> from ttp_rl.objectives import FlowMatchingLoss
>>> from ttp_rl import keys
>>> cfg = TTPConfig.tiny(width=64, expert_width=32, depth=2, heads=2, image_size=16,
...                      patch_size=8, chunk=4)
>>> policy = make_ttp_policy(cfg)
>>> loss = FlowMatchingLoss(policy)
>>> batch = make_fake_batch(cfg, batch_size=2)
>>> loss(batch)["loss_action"].shape
torch.Size([])
>>> policy(make_fake_batch(cfg, batch_size=2, targets=False)).get(keys.ACTION_SAMPLE_KEY).shape
torch.Size([2, 4, 200])
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn

from ttp_rl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_DIM,
    ACTION_FLOW_TIME_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    ACTION_NOISY_KEY,
    ACTION_SAMPLE_KEY,
    ACTION_VELOCITY_KEY,
    IMAGE_KEY,
    INSTRUCTION_KEY,
    INSTRUCTION_TOKENS_KEY,
    INSTRUCTION_TOKENS_MASK_KEY,
    NUM_HANDS,
    NUM_TAXELS,
    STATE_KEY,
    STATE_MASK_KEY,
    TACTILE_AVAILABLE_KEY,
    TACTILE_CHUNK_KEY,
    TACTILE_FLOW_TIME_KEY,
    TACTILE_HISTORY_IS_PAD_KEY,
    TACTILE_HISTORY_KEY,
    TACTILE_NOISY_KEY,
    TACTILE_SAMPLE_KEY,
    TACTILE_VELOCITY_KEY,
)
from ttp_rl.modules.checks import InputSpec, RequireKeys, check_inputs
from ttp_rl.modules.config import TTPConfig
from ttp_rl.modules.experts import TTPExperts
from ttp_rl.modules.model import Observation, TTPModel
from ttp_rl.modules.sampler import FlowSampler
from ttp_rl.modules.tokenizer import InstructionTokenizer
from ttp_rl.modules.understanding import BuiltinUnderstanding
from ttp_rl.objectives.flow_matching import tactile_to_flow

__all__ = ["build_model", "make_ttp_policy", "TTPPolicy", "observation_specs"]


def build_model(config: TTPConfig) -> TTPModel:
    """Build the :class:`TTPModel` of ``config`` (explicit keyword arguments from here down)."""
    c = config
    if c.understanding == "internvl":
        from ttp_rl.modules.internvl import InternVLUnderstanding

        understanding = InternVLUnderstanding.from_pretrained(
            c.vlm_path, image_size=c.image_size, num_views=c.num_views)
        depth, kv_heads, head_dim = understanding.depth, understanding.kv_heads, understanding.head_dim
        heads = c.heads
    else:
        understanding = BuiltinUnderstanding(
            width=c.width, depth=c.depth, heads=c.heads, kv_heads=c.num_kv_heads,
            head_dim=c.attn_head_dim, mlp_hidden=c.mlp_size, image_size=c.image_size,
            patch_size=c.patch_size, num_views=c.num_views, vocab_size=c.vocab_size,
            max_text_len=c.max_text_len)
        depth, heads, kv_heads, head_dim = c.depth, c.heads, c.num_kv_heads, c.attn_head_dim
    experts = TTPExperts(
        width=c.expert_size, depth=depth, heads=heads, kv_heads=kv_heads, head_dim=head_dim,
        mlp_hidden=c.expert_mlp_size, chunk=c.chunk, action_dim=ACTION_DIM, num_hands=NUM_HANDS,
        num_taxels=NUM_TAXELS, tactile_expert=c.tactile_expert, mpg=c.mpg, mpg_dim=c.mpg_size,
        mpg_projections=c.mpg_projections, mpg_lambda=c.mpg_lambda, mpg_tau=c.mpg_tau,
        tactile_min_remaining=1.0 / c.num_denoise_steps)
    return TTPModel(understanding=understanding, experts=experts, action_dim=ACTION_DIM,
                    history=c.history, num_hands=NUM_HANDS, num_taxels=NUM_TAXELS,
                    tactile_residual=c.tactile_residual)


def observation_specs(config: TTPConfig) -> list[InputSpec]:
    """The observation inputs, in :class:`Observation` order."""
    c, h, n = config, NUM_HANDS, NUM_TAXELS
    return [
        InputSpec(IMAGE_KEY, (c.num_views, 3, c.image_size, c.image_size), "uint8"),
        InputSpec(INSTRUCTION_TOKENS_KEY, (-c.max_text_len,), "long"),
        InputSpec(INSTRUCTION_TOKENS_MASK_KEY, (None,), "bool"),
        InputSpec(STATE_KEY, (ACTION_DIM,), "float", finite=True),
        InputSpec(STATE_MASK_KEY, (ACTION_DIM,), "bool"),
        InputSpec(TACTILE_HISTORY_KEY, (c.history, h, n), "float", finite=True),
        InputSpec(TACTILE_HISTORY_IS_PAD_KEY, (c.history,), "bool"),
        InputSpec(TACTILE_AVAILABLE_KEY, (h,), "bool"),
    ]


def _flat(x: torch.Tensor | None, tail: int) -> torch.Tensor | None:
    return None if x is None else x.reshape(-1, *x.shape[x.ndim - tail:])  # [B, *tail]


def _unflat(x: torch.Tensor | None, batch: torch.Size, tail: int) -> torch.Tensor | None:
    return None if x is None else x.reshape(*batch, *x.shape[x.ndim - tail:])  # [*B, *tail]


_OBS_TAILS = (4, 1, 1, 1, 1, 3, 1, 1)


class _VelocityHead(nn.Module):
    """Tensor adapter of :meth:`TTPModel.forward` with key-naming input checks; ``[*B, ...]``."""

    def __init__(self, model: TTPModel, specs: list[InputSpec], *, check_finite: bool = True):
        super().__init__()
        self.model, self.specs, self.check_finite = model, specs, check_finite

    def forward(self, *args):
        batch = check_inputs(self.specs, args, check_finite=self.check_finite)
        tac = self.model.tactile_expert
        obs = Observation(*(_flat(a, t) for a, t in zip(args[:8], _OBS_TAILS)))
        rest = list(args[8:])
        x_act, tau_act = _flat(rest.pop(0), 2), rest.pop(0).reshape(-1)
        x_tac = tau_tac = None
        if tac:
            x_tac, tau_tac = _flat(rest.pop(0), 3), rest.pop(0).reshape(-1)
        is_pad = _flat(rest.pop(0), 1)
        anchor_act = anchor_tac = None
        if self.model.mpg:
            anchor_act = _flat(rest.pop(0), 2)
            # the clean chunk in the tactile flow space (residual: relative to o_t [B, hands, 351])
            ref = obs.tactile_history[:, -1] if self.model.tactile_residual else None
            anchor_tac = tactile_to_flow(_flat(rest.pop(0), 3), ref) if tac else None
        v_act, v_tac, _ = self.model(obs, x_act, tau_act, x_tac, tau_tac, is_pad=is_pad,
                                     anchor_act=anchor_act, anchor_tac=anchor_tac)
        if tac:
            return _unflat(v_act, batch, 2), _unflat(v_tac, batch, 3)
        return _unflat(v_act, batch, 2)


class _SampleHead(nn.Module):
    """Tensor adapter of :class:`FlowSampler` with input checks; ``[*B, ...]`` in and out."""

    def __init__(self, sampler: FlowSampler, specs: list[InputSpec], *, check_finite: bool = True):
        super().__init__()
        self.sampler, self.specs, self.check_finite = sampler, specs, check_finite

    def forward(self, *args):
        batch = check_inputs(self.specs, args, check_finite=self.check_finite)
        obs = Observation(*(_flat(a, t) for a, t in zip(args, _OBS_TAILS)))
        action, tactile = self.sampler.sample(obs)
        if tactile is None:
            return _unflat(action, batch, 2)
        return _unflat(action, batch, 2), _unflat(tactile, batch, 3)


class _NativeAction(nn.Module):
    """Unified chunk ``[*B, K, 200]`` -> the embodiment's native chunk ``[*B, K, native_dim]``."""

    def __init__(self, embodiment_name: str) -> None:
        super().__init__()
        from ttp_rl.spaces.embodiments import get_embodiment

        self.embodiment = get_embodiment(embodiment_name)

    def forward(self, unified: torch.Tensor) -> torch.Tensor:
        # unused unified dims of a sampled chunk are noise, hence strict=False; validate=False
        # keeps the step free of host syncs
        return self.embodiment.from_unified(unified, strict=False, validate=False)


class TTPPolicy(TensorDictSequential):
    """The sampling policy; ``.velocity_module`` (training), ``.model``, ``.config``.

    ``velocity_module`` and ``model`` share the sampler's parameters and are kept out of the
    module registry, so ``policy.state_dict()`` holds each weight once; to checkpoint the
    weights alone, save ``policy.model.state_dict()`` (clean, backbone-first names).
    """

    def __init__(self, *modules, velocity_module: TensorDictSequential, model: TTPModel,
                 config: TTPConfig) -> None:
        super().__init__(*modules)
        object.__setattr__(self, "_velocity_module", velocity_module)
        object.__setattr__(self, "_model", model)
        self.config = config

    @property
    def velocity_module(self) -> TensorDictSequential:
        return self._velocity_module

    @property
    def model(self) -> TTPModel:
        return self._model

    @property
    def sampler(self) -> FlowSampler:
        return self.sampler_module.module.sampler

    @property
    def sampler_module(self) -> TensorDictModule:
        return next(m for m in self.module if isinstance(getattr(m, "module", None), _SampleHead))


def make_ttp_policy(config: TTPConfig, *, tokenize: bool = True, use_cache: bool = True,
                    num_steps: int | None = None, embodiment: str | None = None,
                    native_action_key: NestedKey = ACTION_KEY, check_finite: bool = True,
                    model: TTPModel | None = None,
                    key_map: Mapping[NestedKey, NestedKey] | None = None,
                    compiled: bool = False) -> TTPPolicy:
    """Build the TTP policy.

    Args:
        config: a :class:`TTPConfig` (``TTPConfig.tiny()`` etc.).

    Keyword Args:
        tokenize: prepend an :class:`InstructionTokenizer` (raw strings at
            ``"language_instruction"``; pre-tokenized input takes precedence). ``False``: the
            policy reads ``("observation", "instruction_tokens")`` / ``..._mask`` only.
        use_cache: the sampler's KV cache (``False`` = the packed, recompute-everything schedule).
        num_steps: Euler steps (``None`` = ``config.num_denoise_steps``).
        embodiment: also write the native action chunk of this embodiment (see
            :func:`ttp_rl.spaces.embodiments.get_embodiment`) at ``native_action_key``.
        check_finite: raise on NaN/inf in the float observations.
        model: reuse an existing :class:`TTPModel` (e.g. trained weights) instead of building one.
        key_map: rename keys of ttp_rl's layout, ``{default_key: your_key}``, for everything the
            policy and its velocity module read and write (e.g. an env's image key). The
            modules' ``in_keys`` / ``out_keys`` then show the renamed keys; pair it with
            :meth:`FlowMatchingLoss.set_keys` for the loss's own keys.
        compiled: ``torch.compile`` the sampler's query encoder and per-step velocity (see
            :class:`~ttp_rl.modules.sampler.FlowSampler`; the first chunk pays the compilation).
    """
    model = build_model(config) if model is None else model
    if model.tactile_residual != config.tactile_residual:
        raise ValueError(f"make_ttp_policy: the model's tactile_residual={model.tactile_residual} "
                         f"differs from the config's {config.tactile_residual}")
    kmap = dict(key_map or {})

    def rk(key: NestedKey) -> NestedKey:
        return kmap.get(key, key)

    def rs(specs: list[InputSpec]) -> list[InputSpec]:
        return [dataclasses.replace(s, key=rk(s.key)) for s in specs]

    obs_specs = rs(observation_specs(config))
    obs_keys = [s.key for s in obs_specs]
    c, h, n = config, NUM_HANDS, NUM_TAXELS
    vel_specs = obs_specs + rs([
        InputSpec(ACTION_NOISY_KEY, (c.chunk, ACTION_DIM), "float", finite=True),
        InputSpec(ACTION_FLOW_TIME_KEY, (), "float", finite=True)])
    if c.tactile_expert:
        vel_specs += rs([InputSpec(TACTILE_NOISY_KEY, (c.chunk, h, n), "float", finite=True),
                         InputSpec(TACTILE_FLOW_TIME_KEY, (), "float", finite=True)])
    vel_specs += rs([InputSpec(ACTION_IS_PAD_KEY, (c.chunk,), "bool")])
    if c.mpg:
        vel_specs += rs([InputSpec(ACTION_CHUNK_KEY, (c.chunk, ACTION_DIM), "float")])
        if c.tactile_expert:
            vel_specs += rs([InputSpec(TACTILE_CHUNK_KEY, (c.chunk, h, n), "float")])
    vel_out = [rk(ACTION_VELOCITY_KEY)] + ([rk(TACTILE_VELOCITY_KEY)] if c.tactile_expert else [])
    pre = [InstructionTokenizer(max_len=c.max_text_len, text_key=rk(INSTRUCTION_KEY),
                                tokens_key=rk(INSTRUCTION_TOKENS_KEY),
                                mask_key=rk(INSTRUCTION_TOKENS_MASK_KEY))] if tokenize else []
    velocity = TensorDictModule(_VelocityHead(model, vel_specs, check_finite=check_finite),
                                in_keys=[s.key for s in vel_specs], out_keys=vel_out)
    velocity_module = TensorDictSequential(*pre, RequireKeys(vel_specs), velocity)
    velocity_module.tactile_residual = model.tactile_residual  # read by FlowMatchingLoss

    sampler = FlowSampler(model=model, num_steps=num_steps or c.num_denoise_steps,
                          use_cache=use_cache, chunk=c.chunk, action_dim=ACTION_DIM,
                          num_hands=h, num_taxels=n, compiled=compiled)
    sample_out = [rk(ACTION_SAMPLE_KEY)] + ([rk(TACTILE_SAMPLE_KEY)] if c.tactile_expert else [])
    head = _SampleHead(sampler, obs_specs, check_finite=check_finite)
    modules = [*pre, RequireKeys(obs_specs),
               TensorDictModule(head, in_keys=obs_keys, out_keys=sample_out)]
    if embodiment is not None:
        modules.append(TensorDictModule(_NativeAction(embodiment), in_keys=[sample_out[0]],
                                        out_keys=[native_action_key]))
    return TTPPolicy(*modules, velocity_module=velocity_module, model=model, config=config)
