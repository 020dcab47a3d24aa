"""Where post-training starts: a pre-training checkpoint (found, given or freshly trained) or none.

- :func:`resolve_init` turns the recipe's ``init`` (``auto`` | ``none`` | a path) into a checkpoint
  folder; ``auto`` takes the newest ``<pretrain.search_dir>/*/checkpoints`` and, when there is
  none, runs a short pre-training there with :func:`pretrain_bc.run` (recorded in metrics.json).

Loading the checkpoint's weights into the post-training policy is the library's
(:func:`ttp_rl.train.pretrained.load_pretrained`); this module only decides which checkpoint, and
runs ``pretrain_bc.py`` when there is none.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

__all__ = ["find_checkpoint", "resolve_init"]

log = logging.getLogger("posttrain")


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
