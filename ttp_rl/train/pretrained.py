"""Start post-training from a pre-training checkpoint: its model config and its weights.

:func:`checkpoint_model_config` reads the :class:`~ttp_rl.modules.config.TTPConfig` a
checkpoint was trained with (from its JSON state: the ``ttp_config`` entry, or, for checkpoints
written before it existed, the pre-training recipe's ``config``). :func:`load_pretrained` copies
the checkpoint's weights into a post-training policy by name and shape:

- architecture fields that change parameter shapes (:data:`ARCH_FIELDS`) must match: a clear
  error names the differing ones;
- the chunk / history positional embeddings (``*.pos`` ``[1, K, W]``) are adapted: the first
  ``min(K_old, K_new)`` positions are kept, the rest keep their fresh initialisation;
- for the tactile-blind variant the tactile expert's weights (``experts.tactile.*``) and MPG's
  tactile anchor projection have no place and are dropped;
- checkpoints written before the model was split into components are renamed first
  (:func:`ttp_rl.modules.legacy.upgrade_state_dict`).

Every adapted, dropped or missing parameter is logged and returned. Weights are read with
safetensors (:func:`ttp_rl.train.checkpoint.load_checkpoint`): nothing is unpickled.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Mapping
from pathlib import Path

import torch

__all__ = ["ARCH_FIELDS", "config_from_recipe", "checkpoint_model_config", "load_pretrained"]

logger = logging.getLogger(__name__)

#: TTPConfig fields that fix parameter shapes (chunk / history only size positional embeddings).
ARCH_FIELDS = ("width", "depth", "heads", "kv_heads", "head_dim", "mlp_hidden", "expert_width",
               "expert_mlp_hidden", "image_size", "patch_size", "num_views", "max_text_len",
               "vocab_size", "understanding", "mpg_dim", "mpg_projections")


def config_from_recipe(cfg: Mapping):
    """The TTPConfig of a pre-training recipe config (``model.*`` and ``data.chunk`` /
    ``data.history``, as ``recipes/pretrain_bc.py`` reads them)."""
    from ttp_rl.modules import get_config

    m, d = cfg["model"], cfg["data"]
    sizes = {k: m[k] for k in ("width", "expert_width", "depth", "patch_size")
             if m.get(k) is not None}
    # a checkpoint written before tactile_residual existed trained the paper's absolute form
    return get_config(m["preset"], **sizes, mpg=m["mpg"], tactile_expert=m["tactile_expert"],
                      tactile_residual=m.get("tactile_residual", False),
                      num_denoise_steps=m["num_denoise_steps"], max_text_len=m["max_text_len"],
                      time_distribution=m["time_distribution"],
                      understanding=m["understanding"], vlm_path=m["vlm_path"],
                      chunk=d["chunk"], history=d["history"])


def checkpoint_model_config(extra_state: Mapping, *, where: str = "checkpoint"):
    """The TTPConfig stored with a checkpoint (its ``extra_state``)."""
    from ttp_rl.modules.config import TTPConfig

    saved = extra_state.get("ttp_config")
    if saved is not None:
        names = {f.name for f in dataclasses.fields(TTPConfig)}
        unknown = sorted(set(saved) - names)
        if unknown:
            raise ValueError(f"{where}: ttp_config has fields {unknown} this TTPConfig lacks")
        return TTPConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()})
    if "config" not in extra_state:
        raise ValueError(f"{where}: the state has neither extra_state.ttp_config nor "
                         "extra_state.config (not written by recipes/pretrain_bc.py)")
    return config_from_recipe(extra_state["config"])


def load_pretrained(policy: torch.nn.Module, checkpoint: str | os.PathLike, *, config) -> dict:
    """Load a pre-training checkpoint into ``policy`` (built from ``config``, a TTPConfig).

    ``checkpoint`` is a pretrain_bc run directory, its ``checkpoints/`` folder or one checkpoint.

    Returns ``{"checkpoint", "step", "loaded", "adapted", "dropped", "missing"}`` (names and
    notes); raises ``ValueError`` naming the architecture fields that differ.
    """
    from ttp_rl.train.checkpoint import load_checkpoint

    checkpoint = Path(checkpoint)
    if (checkpoint / "checkpoints").is_dir():  # a pretrain_bc run directory
        checkpoint = checkpoint / "checkpoints"
    ck = load_checkpoint(checkpoint)
    old = checkpoint_model_config(ck.state.get("extra_state", {}), where=str(ck.path))
    diff = {f: (getattr(old, f), getattr(config, f)) for f in ARCH_FIELDS
            if getattr(old, f) != getattr(config, f)}
    if diff:
        pretty = ", ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in diff.items())
        raise ValueError(f"{ck.path}: the pre-training model's architecture differs ({pretty}); "
                         "set model.* to the checkpoint's values or use init=none")
    from ttp_rl.modules.legacy import is_legacy_state_dict, upgrade_state_dict

    weights = ck.model
    if is_legacy_state_dict(weights):
        logger.info("init: %s predates the model's components; its tensors are renamed", ck.path)
        weights = upgrade_state_dict(weights)
    own = policy.state_dict()
    state, adapted, dropped = {}, [], []
    for name, value in weights.items():
        if name not in own:
            dropped.append(name)
            continue
        target = own[name]
        if value.shape == target.shape:
            state[name] = value
        elif name.endswith(".pos") and value.ndim == 3 and value.shape[::2] == target.shape[::2]:
            keep = min(value.shape[1], target.shape[1])
            new = target.clone()  # [1, K_new, W]
            new[:, :keep] = value[:, :keep]
            state[name] = new
            rest = target.shape[1] - keep
            adapted.append(f"{name}: {list(value.shape)} -> {list(target.shape)}, first {keep} "
                           f"positions kept" + (f", {rest} re-initialised" if rest else ""))
        else:
            raise ValueError(f"{ck.path}: parameter {name!r} is {list(value.shape)} in the "
                             f"checkpoint but {list(target.shape)} here; only positional "
                             "embeddings ('*.pos') of the chunk / history are adapted")
    missing = [name for name in own if name not in state]
    policy.load_state_dict({**own, **state})
    for note in adapted:
        logger.info("init: adapted %s", note)
    if dropped:
        logger.info("init: %d checkpoint tensors have no place in this model (dropped): %s",
                    len(dropped), ", ".join(dropped))
    if missing:
        logger.info("init: %d parameters not in the checkpoint keep their initialisation: %s",
                    len(missing), ", ".join(missing))
    logger.info("init: loaded %d tensors from %s (pre-training step %d, chunk %d -> %d)",
                len(state), ck.path, ck.step, old.chunk, config.chunk)
    return {"checkpoint": str(ck.path), "step": ck.step, "loaded": len(state),
            "adapted": adapted, "dropped": dropped, "missing": missing}
