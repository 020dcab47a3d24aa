"""Checkpoints written before the model was split into components load into today's policy.

Until then the policy's weights lived in one ``TTPModel`` (state-dict names ``...sampler.model.
<part>``), and the two experts' layer weights were stacked ``[E, in, out]`` per weight
(``experts.blocks.<i>.<weight>.weight``, ``E = 2``: action, tactile) with one RMSNorm gain
``[E, 1, 1, W_e]``. :func:`upgrade_state_dict` renames every tensor and splits the stacked ones
into each expert's own; the values are unchanged, so an upgraded checkpoint computes exactly what
it computed before.
"""

from __future__ import annotations

import re

import torch

__all__ = ["is_legacy_state_dict", "upgrade_state_dict"]

_PREFIX = re.compile(r"^(?:.*\.)?sampler\.model\.")
_RENAMES = [  # (old name prefix after "sampler.model.", new prefix), first match wins
    ("understanding.image.", "encoders.image_encoder.module."),
    ("understanding.text.", "encoders.text_encoder.module."),
    ("understanding.", "encoders.understanding.module."),
    ("state_encoder.", "encoders.state_encoder.module."),
    ("history_encoder.", "encoders.tactile_history_encoder.module."),
    ("experts.time.", "experts.time."),
    ("experts.action_in.", "experts.action.encoder."),
    ("experts.action_out.", "experts.action.head."),
    ("experts.action_skip.", "experts.action.skip."),
    ("experts.tactile_in.", "experts.tactile.encoder."),
    ("experts.tactile_out.", "experts.tactile.head."),
    ("experts.mpg.", "experts.gate.module."),
]
_LAYER = re.compile(r"^experts\.blocks\.(\d+)\.(qkv_proj|out_proj|gate_up|down)\.weight$")
_LAYER_NAMES = {"qkv_proj": "qkv", "out_proj": "out", "gate_up": "gate_up", "down": "down"}
_EXPERTS = ("action", "tactile")


def is_legacy_state_dict(state: dict) -> bool:
    """Whether ``state`` has the pre-component names (``...sampler.model.*``)."""
    return any(_PREFIX.match(name) for name in state)


def upgrade_state_dict(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A pre-component policy state dict with today's names (others pass through unchanged)."""
    out: dict[str, torch.Tensor] = {}
    for name, value in state.items():
        m = _PREFIX.match(name)
        if m is None:
            out[name] = value
            continue
        rest = name[m.end():]
        layer = _LAYER.match(rest)
        if layer is not None:  # [E, in, out] -> one [in, out] per expert
            i, weight = layer.group(1), _LAYER_NAMES[layer.group(2)]
            for e, expert in zip(range(value.shape[0]), _EXPERTS):
                out[f"experts.{expert}.layers.{i}.{weight}"] = value[e].clone()
            continue
        if rest == "experts.norm.weight":  # [E, 1, 1, W_e] -> one [W_e] per expert
            for e, expert in zip(range(value.shape[0]), _EXPERTS):
                out[f"experts.{expert}.norm"] = value[e, 0, 0].clone()
            continue
        for old, new in _RENAMES:
            if rest.startswith(old):
                out[new + rest[len(old):]] = value
                break
        else:
            raise ValueError(f"upgrade_state_dict: no rule for the pre-component tensor {name!r}")
    return out
