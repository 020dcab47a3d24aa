"""Where post-training starts: a pre-training checkpoint (found, given or freshly trained) or none.

- :func:`resolve_init` turns the recipe's ``init`` (``auto`` | ``none`` | a path) into a checkpoint
  folder; ``auto`` takes the newest ``<pretrain.search_dir>/*/checkpoints`` and, when there is
  none, runs a short pre-training there with :func:`pretrain_bc.run` (recorded in metrics.json).
- :func:`load_pretrained` copies the checkpoint's weights into a post-training policy by name and
  shape. Architecture fields that change parameter shapes (width, depth, ...) must match: a clear
  error names the differing fields. The chunk / history positional embeddings (``*.pos``
  ``[1, K, W]``) are adapted explicitly: the first ``min(K_old, K_new)`` positions are kept, the
  rest keep their fresh initialisation. For the tactile-blind variant, the experts' stacked
  parameters ``[E=2, ...]`` keep their action slice ``e = 0`` (the tactile expert and MPG are
  dropped). Every adapted, dropped or missing parameter is logged and returned.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

__all__ = ["ARCH_FIELDS", "find_checkpoint", "resolve_init", "load_pretrained"]

log = logging.getLogger("posttrain_plugin")

#: TTPConfig fields that fix parameter shapes (chunk / history only size positional embeddings).
ARCH_FIELDS = ("width", "depth", "heads", "kv_heads", "head_dim", "mlp_hidden", "expert_width",
               "expert_mlp_hidden", "image_size", "patch_size", "num_views", "max_text_len",
               "vocab_size", "understanding", "mpg_dim", "mpg_projections")


def find_checkpoint(search_dir: str | Path) -> Path | None:
    """The newest ``<search_dir>/*/checkpoints`` holding a ``latest`` pointer, or None."""
    found = sorted(Path(search_dir).glob("*/checkpoints/latest"), key=lambda p: p.stat().st_mtime)
    return found[-1].parent if found else None


def _short_pretrain(cfg: DictConfig) -> Path:
    """Run pretrain_bc.py's ``run`` with few steps; returns its checkpoints folder."""
    import pretrain_bc

    p = cfg.pretrain
    pcfg = OmegaConf.load(Path(pretrain_bc.CONFIG_DIR) / "pretrain_bc.yaml")
    pcfg.pop("hydra", None)
    stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
    overrides = {
        "run_dir": str(Path(p.search_dir) / f"short_{stamp}"), "seed": int(cfg.seed),
        "deterministic": False, "device": cfg.device, "threads": cfg.threads,
        "train.steps": int(p.steps), "train.batch_size": int(p.batch_size),
        "train.eval_every": int(p.steps), "train.checkpoint_every": int(p.steps),
        "eval.batches": 1, "eval.batch_size": int(p.batch_size), "eval.num_samples": 1,
        "train.compile": False,  # compiling costs more than it saves in a short run
        "model.preset": cfg.model.preset, "model.max_text_len": int(cfg.model.max_text_len),
        "model.understanding": cfg.model.understanding, "model.vlm_path": cfg.model.vlm_path,
    }
    for key, value in overrides.items():
        OmegaConf.update(pcfg, key, value, merge=False)
    log.info("init=auto: no checkpoint under %s; running a %d-step pre-training into %s",
             p.search_dir, p.steps, pcfg.run_dir)
    pretrain_bc.run(pcfg)
    return Path(pcfg.run_dir) / "checkpoints"


def resolve_init(cfg: DictConfig) -> tuple[Path | None, dict]:
    """``cfg.init`` -> (checkpoint folder or None, a JSON-able record of the choice)."""
    init = str(cfg.init)
    if init == "none":
        return None, {"mode": "none", "checkpoint": None}
    if init == "auto":
        found = find_checkpoint(cfg.pretrain.search_dir)
        if found is not None:
            return found, {"mode": "auto:found", "checkpoint": str(found)}
        t0 = time.perf_counter()
        made = _short_pretrain(cfg)
        return made, {"mode": "auto:short_pretrain", "checkpoint": str(made),
                      "pretrain_steps": int(cfg.pretrain.steps),
                      "pretrain_s": time.perf_counter() - t0}
    path = Path(init).expanduser()
    if (path / "checkpoints").is_dir():
        path = path / "checkpoints"
    if not ((path / "latest").exists() or (path / "state.json").exists()):
        raise SystemExit(f"init={init!r}: not a pretrain_bc run directory, checkpoints folder or "
                         "checkpoint folder (no checkpoints/, latest or state.json there); "
                         "use init=auto or init=none")
    return path, {"mode": "path", "checkpoint": str(path)}


def _pretrain_config(saved: dict):
    import pretrain_bc

    if "config" not in saved:
        raise ValueError("the checkpoint's state.json has no extra_state.config (not written by "
                         "recipes/pretrain_bc.py)")
    return pretrain_bc._model_config(OmegaConf.create(saved["config"]))


def load_pretrained(policy: torch.nn.Module, checkpoint: str | Path, *, config) -> dict:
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
    old = _pretrain_config(ck.state.get("extra_state", {}))
    diff = {f: (getattr(old, f), getattr(config, f)) for f in ARCH_FIELDS
            if getattr(old, f) != getattr(config, f)}
    if diff:
        pretty = ", ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in diff.items())
        raise ValueError(f"{ck.path}: the pre-training model's architecture differs ({pretty}); "
                         "set model.* to the checkpoint's values or use init=none")
    own = policy.state_dict()
    state, adapted, dropped = {}, [], []
    for name, value in ck.model.items():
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
        elif (".experts." in name and value.shape[0] == 2 and target.shape[0] == 1
              and value.shape[1:] == target.shape[1:]):
            state[name] = value[:1].clone()  # stacked experts [E, ...]: e = 0 is the action one
            adapted.append(f"{name}: {list(value.shape)} -> {list(target.shape)}, the action "
                           "expert kept, the tactile expert dropped")
        else:
            raise ValueError(f"{ck.path}: parameter {name!r} is {list(value.shape)} in the "
                             f"checkpoint but {list(target.shape)} here; only positional "
                             "embeddings ('*.pos') of the chunk / history are adapted")
    missing = [name for name in own if name not in state]
    policy.load_state_dict({**own, **state})
    for note in adapted:
        log.info("init: adapted %s", note)
    if dropped:
        log.info("init: %d checkpoint tensors have no place in this model (dropped): %s",
                 len(dropped), ", ".join(dropped))
    if missing:
        log.info("init: %d parameters not in the checkpoint keep their initialisation: %s",
                 len(missing), ", ".join(missing))
    log.info("init: loaded %d tensors from %s (pre-training step %d, chunk %d -> %d)",
             len(state), ck.path, ck.step, old.chunk, config.chunk)
    return {"checkpoint": str(ck.path), "step": ck.step, "loaded": len(state),
            "adapted": adapted, "dropped": dropped, "missing": missing}
