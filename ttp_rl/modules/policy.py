"""``make_ttp_policy``: TTP's components composed into a sampling policy and a velocity module.

The data flow (flat batch ``B``; :mod:`ttp_rl.modules.components` lists every component's keys)::

    image [B, V, 3, H, W] --image_encoder--> [B, V P, W] --+
    tokens [B, T_l] ------text_encoder-----> [B, T_l, W] --+
    state, mask [B, 200] --state_encoder---> [B, 1, W] ----+--query--> S_Q [B, N_q, W], mask
    history [B, L, 2, 351] -tactile_history_encoder-> [B, L, W]      |
                                                          understanding (once per chunk)
                                                                      v
                                 context: keys / values [B, depth, H_kv, N_q, D], mask [B, N_q]
                                                                      |
    noisy chunks [B, K, 200], [B, K, 2, 351], flow times [B] --experts (MoT: action_expert,
                                      tactile_expert, gate)--> velocities, same shapes

The policy (``policy(td)``) samples: it reads the observation keys and writes
``("vla_action", "sample")`` ``[*B, K, 200]`` and ``("vla_tactile", "sample")``
``[*B, K, hands, 351]`` (tactile data units, not clipped), and optionally the embodiment's native
action. ``policy.velocity_module`` is the training-time velocity field the loss calls: it reads
the observation, the noisy chunks and flow times written by
:class:`~ttp_rl.objectives.FlowMatchingLoss`, the chunk pad mask and (with MPG) the clean chunks
as noise-free anchors, and writes the velocities. Both run the same components.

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
import logging
from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey, unravel_key
from torch import nn

from ttp_rl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_DIM,
    ACTION_FLOW_TIME_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    ACTION_NOISY_KEY,
    ACTION_SAMPLE_KEY,
    CONTEXT_KEYS_KEY,
    CONTEXT_MASK_KEY,
    CONTEXT_VALUES_KEY,
    IMAGE_KEY,
    INSTRUCTION_KEY,
    INSTRUCTION_TOKENS_KEY,
    INSTRUCTION_TOKENS_MASK_KEY,
    NUM_HANDS,
    NUM_TAXELS,
    QUERY_MASK_KEY,
    QUERY_TOKENS_KEY,
    STATE_KEY,
    STATE_MASK_KEY,
    TACTILE_AVAILABLE_KEY,
    TACTILE_CHUNK_KEY,
    TACTILE_FLOW_TIME_KEY,
    TACTILE_HISTORY_IS_PAD_KEY,
    TACTILE_HISTORY_KEY,
    TACTILE_NOISY_KEY,
    TACTILE_SAMPLE_KEY,
)
from ttp_rl.modules.checks import InputSpec, RequireKeys, check_inputs
from ttp_rl.modules.components import (
    COMPONENT_NAMES,
    ENCODER_NAMES,
    build_components,
    describe_components,
    run_components,
)
from ttp_rl.modules.config import TTPConfig
from ttp_rl.modules.mot import MixtureOfTransformers, QueryContext
from ttp_rl.modules.sampler import FlowSampler
from ttp_rl.modules.tokenizer import InstructionTokenizer

__all__ = ["make_ttp_policy", "TTPPolicy", "observation_specs"]

logger = logging.getLogger(__name__)


def observation_specs(config: TTPConfig) -> list[InputSpec]:
    """The observation inputs (``[*B, ...]``) the policy checks at its edge."""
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


def _velocity_specs(config: TTPConfig, experts: MixtureOfTransformers) -> list[InputSpec]:
    c, h, n = config, NUM_HANDS, NUM_TAXELS
    specs = observation_specs(config) + [
        InputSpec(ACTION_NOISY_KEY, (c.chunk, ACTION_DIM), "float", finite=True),
        InputSpec(ACTION_FLOW_TIME_KEY, (), "float", finite=True)]
    if experts.tactile is not None:
        specs += [InputSpec(TACTILE_NOISY_KEY, (c.chunk, h, n), "float", finite=True),
                  InputSpec(TACTILE_FLOW_TIME_KEY, (), "float", finite=True)]
    specs.append(InputSpec(ACTION_IS_PAD_KEY, (c.chunk,), "bool"))
    if experts.gate is not None:
        specs.append(InputSpec(ACTION_CHUNK_KEY, (c.chunk, ACTION_DIM), "float"))
        if experts.tactile is not None:
            specs.append(InputSpec(TACTILE_CHUNK_KEY, (c.chunk, h, n), "float"))
    return specs


class _Edge:
    """The policy's tensordict edge: checks ``specs``, flattens ``[*B]`` to ``B`` and renames
    the user's keys (``key_map``) to the components' keys, and back."""

    def __init__(self, specs: list[InputSpec], rename, check_finite: bool) -> None:
        self.inner = [unravel_key(s.key) for s in specs]
        self.specs = [dataclasses.replace(s, key=rename(s.key)) for s in specs]
        self.check_finite = check_finite

    def read(self, td: TensorDictBase) -> tuple[dict, torch.Size]:
        vals = [td.get(s.key) for s in self.specs]
        batch = check_inputs(self.specs, vals, check_finite=self.check_finite)
        return {k: v.reshape(-1, *v.shape[len(batch):])  # [B, *tail]
                for k, v in zip(self.inner, vals)}, batch


class _VelocityModule(TensorDictModuleBase):
    """Training-time velocity field: the components over the observation and the noisy chunks."""

    def __init__(self, policy: TTPPolicy, specs: list[InputSpec], rename,
                 check_finite: bool) -> None:
        super().__init__()
        # the policy's components, registered here too, so .parameters() are the policy's
        self.encoders, self.experts = policy.encoders, policy.experts
        object.__setattr__(self, "_policy", policy)
        self.edge = _Edge(specs, rename, check_finite)
        self.in_keys = [s.key for s in self.edge.specs]
        self.out_keys = [rename(k) for k in policy.experts.out_keys]
        self.tactile_residual = policy.experts.tactile_residual  # read by FlowMatchingLoss

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        values, batch = self.edge.read(tensordict)
        out = self._policy.velocity_values(values)
        for key, inner in zip(self.out_keys, self._policy.experts.out_keys, strict=True):
            v = out[unravel_key(inner)]
            tensordict.set(key, v.reshape(*batch, *v.shape[1:]))  # [*B, K, ...]
        return tensordict


class TTPPolicy(TensorDictModuleBase):
    """TTP's components composed: ``policy(td)`` samples, ``policy.velocity_module`` is the
    velocity field for :class:`~ttp_rl.objectives.FlowMatchingLoss`.

    Attributes:
        encoders: ``nn.ModuleDict`` of the observation side (:data:`ENCODER_NAMES`, in order).
        experts: the :class:`~ttp_rl.modules.mot.MixtureOfTransformers` (action expert, tactile
            expert, gate).
        components: every component by name (:data:`COMPONENT_NAMES`), see :meth:`describe`.
        sampler: the :class:`~ttp_rl.modules.sampler.FlowSampler` over these components.
        velocity_module, config.
    """

    def __init__(self, *, components: Mapping[str, nn.Module | None], config: TTPConfig,
                 tokenize: bool, use_cache: bool, num_steps: int | None,
                 embodiment: str | None, native_action_key: NestedKey, check_finite: bool,
                 key_map: Mapping[NestedKey, NestedKey], compiled: bool) -> None:
        super().__init__()
        c, self.config = config, config
        self.encoders = nn.ModuleDict({n: components[n] for n in ENCODER_NAMES
                                       if components.get(n) is not None})
        self.experts = components["experts"]
        mapping = {unravel_key(k): v for k, v in key_map.items()}

        def rename(key: NestedKey) -> NestedKey:
            return mapping.get(unravel_key(key), key)

        self.tokenizer = None
        if tokenize:  # a pretrained language model reads its own tokenizer's ids
            tok_keys = dict(text_key=rename(INSTRUCTION_KEY),
                            tokens_key=rename(INSTRUCTION_TOKENS_KEY),
                            mask_key=rename(INSTRUCTION_TOKENS_MASK_KEY))
            if c.understanding == "internvl":
                from ttp_rl.modules.checkpoint_tokenizer import CheckpointTokenizer

                self.tokenizer = CheckpointTokenizer(path=c.vlm_path, max_len=c.max_text_len,
                                                     **tok_keys)
            else:
                self.tokenizer = InstructionTokenizer(max_len=c.max_text_len, **tok_keys)
        self.edge = _Edge(observation_specs(c), rename, check_finite)
        self.require = RequireKeys(self.edge.specs)
        self.sample_keys = [rename(ACTION_SAMPLE_KEY)]
        if self.experts.tactile is not None:
            self.sample_keys.append(rename(TACTILE_SAMPLE_KEY))
        self.native = None
        if embodiment is not None:
            from ttp_rl.spaces.embodiments import get_embodiment

            self.native = (get_embodiment(embodiment), native_action_key)
        pre = [self.tokenizer] if tokenize else []
        made = {unravel_key(k) for m in pre for k in m.out_keys}  # as TensorDictSequential does
        self.in_keys = list(dict.fromkeys([k for m in pre for k in m.in_keys] + [
            s.key for s in self.edge.specs if unravel_key(s.key) not in made]))
        self.out_keys = list(self.sample_keys) + ([native_action_key] if self.native else [])
        velocity = _VelocityModule(self, _velocity_specs(c, self.experts), rename, check_finite)
        vel = TensorDictSequential(*pre, RequireKeys(velocity.edge.specs), velocity)
        vel.tactile_residual = velocity.tactile_residual
        object.__setattr__(self, "_velocity_module", vel)  # shares this policy's parameters
        self.sampler = FlowSampler(policy=self, num_steps=num_steps or c.num_denoise_steps,
                                   use_cache=use_cache, chunk=c.chunk, action_dim=ACTION_DIM,
                                   num_hands=NUM_HANDS, num_taxels=NUM_TAXELS, compiled=compiled)

    # -- the composition ---------------------------------------------------------------------
    @property
    def understanding(self) -> TensorDictModuleBase:
        return self.encoders["understanding"]

    @property
    def components(self) -> dict[str, TensorDictModuleBase]:
        """The named components, in the order they run: the encoders, the understanding
        expert, ``experts`` (the Mixture-of-Transformers of the action and tactile experts) and
        the ``gate`` it runs; the experts themselves are ``experts.action`` /
        ``experts.tactile``."""
        comps: dict[str, TensorDictModuleBase] = dict(self.encoders.items())
        comps["experts"] = self.experts
        if self.experts.gate is not None:
            comps["gate"] = self.experts.gate
        return comps

    def set_activation_checkpointing(self, enabled: bool = True) -> list[str]:
        """Recompute every transformer layer in the backward instead of storing its activations
        (``torch.utils.checkpoint``, non-reentrant: the same gradients, about one more forward
        of compute, activation memory of one layer instead of all): the built-in understanding
        expert's layers and the experts' joint layers. Returns the components switched; an
        understanding backbone without the switch (InternVL: use its own
        ``gradient_checkpointing_enable``) is left as it is, and named in the log."""
        switched = []
        backbone = getattr(self.understanding, "module", self.understanding)
        if hasattr(backbone, "checkpoint_layers"):
            backbone.checkpoint_layers = bool(enabled)
            switched.append("understanding")
        else:
            logger.info("activation checkpointing: %s has no per-layer switch; left as it is",
                        type(backbone).__name__)
        self.experts.checkpoint_layers = bool(enabled)
        switched.append("experts")
        return switched

    def describe(self) -> str:
        """The components with their module class, keys and parameter counts, as a table."""
        return describe_components(self.components)

    @property
    def velocity_module(self) -> TensorDictSequential:
        return self._velocity_module

    def observation_values(self, tensordict: TensorDictBase) -> dict:
        """The observation, checked, as the components read it: ``{key: [B, ...]}`` (``[*B]``
        flattened; the sampler's and :meth:`encode`'s input)."""
        return self.edge.read(tensordict)[0]

    def query(self, values: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoders before the understanding expert: query tokens ``[B, N_q, W]``, mask."""
        out = run_components([m for n, m in self.encoders.items() if n != "understanding"],
                             dict(values))
        return out[QUERY_TOKENS_KEY], out[QUERY_MASK_KEY]

    def encode(self, values: dict) -> QueryContext:
        """The cacheable context from the observation ``values`` (``{key: [B, ...]}``)."""
        out = run_components(self.encoders.values(), dict(values))
        return QueryContext(out[CONTEXT_KEYS_KEY], out[CONTEXT_VALUES_KEY], out[CONTEXT_MASK_KEY])

    def velocity_values(self, values: dict) -> dict:
        """One training velocity evaluation: every component over ``values`` (observation,
        noisy chunks, flow times, pad mask, clean chunks) -> ``{velocity key: tensor}``."""
        return self.experts.velocity_values(run_components(self.encoders.values(), dict(values)))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.tokenizer is not None:
            tensordict = self.tokenizer(tensordict)
        self.require(tensordict)
        values, batch = self.edge.read(tensordict)
        out = self.sampler.sample(values)
        for key, v in zip(self.sample_keys, out, strict=False):
            tensordict.set(key, v.reshape(*batch, *v.shape[1:]))  # [*B, K, ...]
        if self.native is not None:
            embodiment, key = self.native
            # unused unified dims of a sampled chunk are noise, hence strict=False; validate=False
            # keeps the step free of host syncs
            unified = tensordict.get(self.sample_keys[0])
            tensordict.set(key, embodiment.from_unified(unified, strict=False, validate=False))
        return tensordict


def make_ttp_policy(config: TTPConfig, *, tokenize: bool = True, use_cache: bool = True,
                    num_steps: int | None = None, embodiment: str | None = None,
                    native_action_key: NestedKey = ACTION_KEY, check_finite: bool = True,
                    components: Mapping[str, nn.Module | None] | None = None,
                    key_map: Mapping[NestedKey, NestedKey] | None = None,
                    compiled: bool = False) -> TTPPolicy:
    """Build the TTP policy from ``config``'s components.

    Args:
        config: a :class:`TTPConfig` (``TTPConfig.tiny()`` etc.).

    Keyword Args:
        tokenize: prepend a tokenizer of the raw strings at ``"language_instruction"``
            (pre-tokenized input takes precedence): the built-in byte-level
            :class:`InstructionTokenizer`, or with ``understanding="internvl"`` the checkpoint's
            own (:class:`~ttp_rl.modules.checkpoint_tokenizer.CheckpointTokenizer`; a
            checkpoint without one is refused). ``False``: the policy reads
            ``("observation", "instruction_tokens")`` / ``..._mask`` only.
        use_cache: the sampler's KV cache (``False`` = the packed, recompute-everything schedule).
        num_steps: Euler steps (``None`` = ``config.num_denoise_steps``).
        embodiment: also write the native action chunk of this embodiment (see
            :func:`ttp_rl.spaces.embodiments.get_embodiment`) at ``native_action_key``.
        check_finite: raise on NaN/inf in the float observations.
        components: replace or leave out components by name (:data:`COMPONENT_NAMES`), e.g.
            ``{"tactile_history_encoder": my_module}`` (a ``TensorDictModule`` bound to the same
            keys), ``{"gate": None}`` or ``{"tactile_expert": None}``; the experts are
            :class:`~ttp_rl.modules.experts.ActionExpert` / ``TactileExpert`` modules. Passing
            another policy's ``.components`` shares its weights.
        key_map: rename keys of ttp_rl's layout, ``{default_key: your_key}``, for everything the
            policy and its velocity module read and write at their edge (e.g. an env's image
            key); pair it with :meth:`FlowMatchingLoss.set_keys` for the loss's own keys.
        compiled: ``torch.compile`` the sampler's query encoding and per-step velocity (see
            :class:`~ttp_rl.modules.sampler.FlowSampler`; the first chunk pays the compilation).
    """
    given = dict(components or {})
    unknown = sorted(set(given) - set(COMPONENT_NAMES) - {"experts"})
    if unknown:
        raise ValueError(f"make_ttp_policy: unknown components {unknown}; known: "
                         f"{list(COMPONENT_NAMES)}")
    time = None
    mot = given.pop("experts", None)
    if mot is not None:  # another policy's experts: their parts (and time embedding) are reused
        time = mot.time
        for name, part in (("action_expert", mot.action), ("tactile_expert", mot.tactile),
                           ("gate", mot.gate)):
            given.setdefault(name, part)
    built = build_components(config, time=time, **given)
    return TTPPolicy(components=built, config=config, tokenize=tokenize, use_cache=use_cache,
                     num_steps=num_steps, embodiment=embodiment,
                     native_action_key=native_action_key, check_finite=check_finite,
                     key_map=dict(key_map or {}), compiled=compiled)

