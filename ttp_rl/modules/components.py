"""TTP's components, each a TensorDictModule bound to keys of :mod:`ttp_rl.keys`, and their builder.

=========================== ========================================= =============================
component                    reads                                     writes
=========================== ========================================= =============================
``image_encoder``            ``IMAGE_KEY`` uint8 ``[B, V, 3, H, W]``    ``QUERY_IMAGE_KEY``
``text_encoder``             ``INSTRUCTION_TOKENS_KEY`` ``[B, T_l]``    ``QUERY_TEXT_KEY``
``state_encoder``            ``STATE_KEY``, ``STATE_MASK_KEY``          ``QUERY_STATE_KEY``
``tactile_history_encoder``  ``TACTILE_HISTORY_KEY``, ``..._AVAILABLE`` ``QUERY_TACTILE_KEY``
``query``                    the four above, the token / history masks  ``QUERY_TOKENS_KEY``, ``_MASK``
``understanding``            ``QUERY_TOKENS_KEY``, ``QUERY_MASK_KEY``   ``CONTEXT_*_KEY`` (cacheable)
``experts``                  context, noisy chunks, flow times, ...    ``*_VELOCITY_KEY``
``gate`` (in ``experts``)    ``ANSWER_FEATURES/ANCHORS/MASK_KEY``       ``ANSWER_FEATURES_KEY``, gate
=========================== ========================================= =============================

``experts`` is the :class:`~ttp_rl.modules.mot.MixtureOfTransformers` coupling of the
:class:`~ttp_rl.modules.experts.ActionExpert` and :class:`~ttp_rl.modules.experts.TactileExpert`
(``action_expert`` / ``tactile_expert`` by name), and runs the gate between the experts' final norm
and their velocity heads. With InternVL there is no image or text encoder: the understanding expert
reads the images and the instruction tokens itself. Every component reads and writes a flat batch
``[B, ...]``; :class:`~ttp_rl.modules.TTPPolicy` flattens ``[*B]`` at its edge.

A component is a ``TensorDictModule`` around a pure tensor module (the policy's sampler calls that
module on tensors, positionally in ``in_keys`` order, so a step pays no tensordict overhead); any
other ``TensorDictModuleBase`` also works, run on a tensordict.
"""

from __future__ import annotations

from collections.abc import Iterable, MutableMapping

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import unravel_key
from torch import nn

from ttp_rl.keys import (
    ACTION_DIM,
    ANSWER_ANCHORS_KEY,
    ANSWER_FEATURES_KEY,
    ANSWER_MASK_KEY,
    CONTEXT_KEYS_KEY,
    CONTEXT_MASK_KEY,
    CONTEXT_VALUES_KEY,
    GATE_KEY,
    IMAGE_KEY,
    INSTRUCTION_TOKENS_KEY,
    INSTRUCTION_TOKENS_MASK_KEY,
    NUM_HANDS,
    NUM_TAXELS,
    QUERY_IMAGE_KEY,
    QUERY_MASK_KEY,
    QUERY_STATE_KEY,
    QUERY_TACTILE_KEY,
    QUERY_TEXT_KEY,
    QUERY_TOKENS_KEY,
    STATE_KEY,
    STATE_MASK_KEY,
    TACTILE_AVAILABLE_KEY,
    TACTILE_HISTORY_IS_PAD_KEY,
    TACTILE_HISTORY_KEY,
)
from ttp_rl.modules.config import TTPConfig
from ttp_rl.modules.encoders import (
    ImagePatchEncoder,
    QueryAssembler,
    StateEncoder,
    TactileHistoryEncoder,
    TextEncoder,
    TimeEmbedding,
)
from ttp_rl.modules.experts import ActionExpert, TactileExpert
from ttp_rl.modules.mot import MixtureOfTransformers
from ttp_rl.modules.mpg import ManifoldPreservingGate
from ttp_rl.modules.transformer import EXPERT_WEIGHTS, init_expert_weight
from ttp_rl.modules.understanding import BuiltinUnderstanding

__all__ = ["ENCODER_NAMES", "COMPONENT_NAMES", "build_components", "run_components",
           "describe_components", "gate_module"]

#: The observation side, in the order it runs.
ENCODER_NAMES = ("image_encoder", "text_encoder", "state_encoder", "tactile_history_encoder",
                 "query", "understanding")
#: Every name :func:`build_components` and ``make_ttp_policy(components=...)`` know.
COMPONENT_NAMES = ENCODER_NAMES + ("action_expert", "tactile_expert", "gate")

_ANSWER_KEYS = [ANSWER_FEATURES_KEY, ANSWER_ANCHORS_KEY, ANSWER_MASK_KEY]


def gate_module(gate: nn.Module) -> TensorDictModule:
    """Bind a gate's tensor module (``(features [B, N, W_e], anchors [B, E, W_e], mask [B, N],
    directions=None) -> (features, gate [B])``) to the gate's keys."""
    return TensorDictModule(gate, in_keys=list(_ANSWER_KEYS), out_keys=[ANSWER_FEATURES_KEY,
                                                                        GATE_KEY])


def init_layers_interleaved(experts: Iterable[nn.Module | None]) -> None:
    """Draw the experts' layer weights layer by layer, weight by weight, expert by expert: the
    order in which ttp_rl drew them when they were one stacked ``[E, in, out]`` tensor per weight,
    so a seed still builds the same model."""
    experts = [e for e in experts if e is not None]
    for i in range(len(experts[0].layers) if experts else 0):
        for name in EXPERT_WEIGHTS:
            for e in experts:
                init_expert_weight(getattr(e.layers[i], name))


def build_components(config: TTPConfig, *, time: TimeEmbedding | None = None,
                     **replace: nn.Module | None) -> dict[str, nn.Module | None]:
    """Every component of ``config``'s policy, bound to its keys, by name (see the table above);
    ``replace`` overrides a component by name (``None`` leaves it out where that is allowed:
    ``tactile_expert`` ("w/o tac-pred") and ``gate`` ("w/o MPG")); ``time``: the experts'
    flow-time embedding (``None`` = a new one).

    The built components are created in a fixed order (the understanding side, the experts, the
    gate, then the state and history encoders), the order ttp_rl has always drawn their random
    initialisation in, so ``torch.manual_seed(s)`` gives the same weights as before the model was
    split into components.
    """
    unknown = sorted(set(replace) - set(COMPONENT_NAMES))
    if unknown:
        raise ValueError(f"unknown components {unknown}; known: {list(COMPONENT_NAMES)}")
    for name in ENCODER_NAMES + ("action_expert",):
        if name in replace and replace[name] is None and not (
                name in ("image_encoder", "text_encoder") and config.understanding == "internvl"):
            raise ValueError(f"component {name!r} cannot be left out (None)")
    c = config
    built: dict[str, nn.Module | None] = {}
    if c.understanding == "internvl":
        from ttp_rl.modules.internvl import InternVLUnderstanding

        und = replace.get("understanding")
        if und is None:
            und = InternVLUnderstanding.from_pretrained(c.vlm_path, image_size=c.image_size,
                                                        num_views=c.num_views)
        backbone = getattr(und, "module", und)  # its shape sizes the experts and encoders
        width, depth = backbone.width, backbone.depth
        kv_heads, head_dim = backbone.kv_heads, backbone.head_dim
        if not isinstance(und, TensorDictModuleBase):
            und = TensorDictModule(und, in_keys=[IMAGE_KEY, INSTRUCTION_TOKENS_KEY,
                                                 INSTRUCTION_TOKENS_MASK_KEY, QUERY_TOKENS_KEY,
                                                 QUERY_MASK_KEY],
                                   out_keys=[CONTEXT_KEYS_KEY, CONTEXT_VALUES_KEY,
                                             CONTEXT_MASK_KEY])
        built["image_encoder"] = built["text_encoder"] = None
        built["query"] = TensorDictModule(
            QueryAssembler(image_text=False), in_keys=[QUERY_STATE_KEY, QUERY_TACTILE_KEY,
                                                       TACTILE_HISTORY_IS_PAD_KEY],
            out_keys=[QUERY_TOKENS_KEY, QUERY_MASK_KEY])
        built["understanding"] = und
        replace = {k: v for k, v in replace.items() if k != "understanding"}
    else:
        width, depth, kv_heads, head_dim = c.width, c.depth, c.num_kv_heads, c.attn_head_dim
        if "image_encoder" not in replace:
            built["image_encoder"] = TensorDictModule(
                ImagePatchEncoder(width=width, image_size=c.image_size, patch_size=c.patch_size,
                                  num_views=c.num_views),
                in_keys=[IMAGE_KEY], out_keys=[QUERY_IMAGE_KEY])
        if "text_encoder" not in replace:
            built["text_encoder"] = TensorDictModule(
                TextEncoder(width=width, vocab_size=c.vocab_size, max_len=c.max_text_len),
                in_keys=[INSTRUCTION_TOKENS_KEY], out_keys=[QUERY_TEXT_KEY])
        if "understanding" not in replace:
            built["understanding"] = TensorDictModule(
                BuiltinUnderstanding(width=width, depth=depth, heads=c.heads, kv_heads=kv_heads,
                                     head_dim=head_dim, mlp_hidden=c.mlp_size),
                in_keys=[QUERY_TOKENS_KEY, QUERY_MASK_KEY],
                out_keys=[CONTEXT_KEYS_KEY, CONTEXT_VALUES_KEY, CONTEXT_MASK_KEY])
        built["query"] = TensorDictModule(
            QueryAssembler(), in_keys=[QUERY_IMAGE_KEY, QUERY_TEXT_KEY,
                                       INSTRUCTION_TOKENS_MASK_KEY, QUERY_STATE_KEY,
                                       QUERY_TACTILE_KEY, TACTILE_HISTORY_IS_PAD_KEY],
            out_keys=[QUERY_TOKENS_KEY, QUERY_MASK_KEY])
    we = c.expert_size
    shape = dict(width=we, depth=depth, heads=c.heads, kv_heads=kv_heads, head_dim=head_dim,
                 mlp_hidden=c.expert_mlp_size, chunk=c.chunk)
    if time is None:
        time = TimeEmbedding(width=we)  # shared by the experts, one call per forward
    fresh = []
    if "action_expert" not in replace:
        built["action_expert"] = ActionExpert(**shape, action_dim=ACTION_DIM, init_layers=False)
        fresh.append(built["action_expert"])
    if "tactile_expert" not in replace:
        built["tactile_expert"] = TactileExpert(
            **shape, num_hands=NUM_HANDS, num_taxels=NUM_TAXELS,
            min_remaining=1.0 / c.num_denoise_steps, init_layers=False) if c.tactile_expert else None
        fresh.append(built["tactile_expert"])
    init_layers_interleaved(fresh)
    if "gate" not in replace:
        num = 1 + (replace.get("tactile_expert", built.get("tactile_expert")) is not None)
        built["gate"] = gate_module(ManifoldPreservingGate(
            width=we, dim=c.mpg_size, num_projections=c.mpg_projections, lam=c.mpg_lambda,
            tau=c.mpg_tau, num_anchors=num)) if c.mpg else None
    if "state_encoder" not in replace:
        built["state_encoder"] = TensorDictModule(
            StateEncoder(width=width, action_dim=ACTION_DIM),
            in_keys=[STATE_KEY, STATE_MASK_KEY], out_keys=[QUERY_STATE_KEY])
    if "tactile_history_encoder" not in replace:
        built["tactile_history_encoder"] = TensorDictModule(
            TactileHistoryEncoder(width=width, history=c.history, num_hands=NUM_HANDS,
                                  num_taxels=NUM_TAXELS),
            in_keys=[TACTILE_HISTORY_KEY, TACTILE_AVAILABLE_KEY], out_keys=[QUERY_TACTILE_KEY])
    built.update(replace)
    built["experts"] = MixtureOfTransformers(
        time=time, action=built["action_expert"], tactile=built["tactile_expert"],
        gate=built["gate"], heads=c.heads, kv_heads=kv_heads, head_dim=head_dim,
        tactile_residual=c.tactile_residual)
    if c.understanding == "internvl":  # the answer's queries/keys made as the context keys were
        backbone = getattr(built["understanding"], "module", built["understanding"])
        built["experts"].rotary = getattr(backbone, "answer_rotary", None)
    return built


def run_components(components: Iterable[TensorDictModuleBase | None],
                   values: MutableMapping) -> MutableMapping:
    """Run ``components`` in order over ``values`` (``{key: tensor}``, flat batch ``B``): each
    reads its ``in_keys`` and adds its ``out_keys``. A ``TensorDictModule`` is called on its
    tensors directly; any other ``TensorDictModuleBase`` on a tensordict of its inputs."""
    for comp in components:
        if comp is None:
            continue
        try:
            inputs = [values[unravel_key(k)] for k in comp.in_keys]
        except KeyError as err:
            raise KeyError(f"component {type(comp).__name__} reads {err.args[0]!r}, which no "
                           f"earlier component wrote nor the input holds") from None
        if type(comp) is TensorDictModule:
            out = comp.module(*inputs)
            out = (out,) if isinstance(out, torch.Tensor) else tuple(out)
        else:
            batch = inputs[0].shape[:1] if inputs else torch.Size([])
            td = comp(TensorDict(dict(zip(comp.in_keys, inputs)), batch_size=batch))
            out = tuple(td.get(k) for k in comp.out_keys)
        values.update(zip((unravel_key(k) for k in comp.out_keys), out, strict=True))
    return values


def describe_components(components: dict[str, TensorDictModuleBase]) -> str:
    """A table of the components: name, module class, parameters, keys read and written; the
    experts (parts of the ``experts`` component) follow it as ``experts.action`` /
    ``experts.tactile`` with the keys of their modality."""
    rows = []
    for name, comp in components.items():
        rows.append((name, type(getattr(comp, "module", comp)).__name__,
                     sum(p.numel() for p in comp.parameters()), comp.in_keys, comp.out_keys))
        if isinstance(comp, MixtureOfTransformers):
            for part, e in (("action", comp.action), ("tactile", comp.tactile)):
                if e is not None:
                    rows.append((f"{name}.{part}", type(e).__name__,
                                 sum(p.numel() for p in e.parameters()),
                                 [e.noisy_key, e.flow_time_key], [e.velocity_key]))
    name_w = max(len(r[0]) for r in rows)
    kind_w = max(len(r[1]) for r in rows)
    lines = []
    for name, kind, params, keys_in, keys_out in rows:
        lines.append(f"{name.ljust(name_w)}  {kind.ljust(kind_w)}  {params:>9,d} params")
        lines.append(f"{'':{name_w}}    reads:  {', '.join(map(_short, keys_in))}")
        lines.append(f"{'':{name_w}}    writes: {', '.join(map(_short, keys_out))}")
    return "\n".join(lines)


def _short(key) -> str:
    key = unravel_key(key)
    return ".".join(key) if isinstance(key, tuple) else str(key)
