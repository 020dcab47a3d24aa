"""The part of a composed recipe config that shapes a run's result: what a cached cell is keyed by.

The suite's and the ablations' cells (:mod:`ttp_rl.suite.cells`) are cached by a hash of their
settings. Keyed by the command-line overrides alone, a cell computed before a config default
changed would be reused after it; keyed by the composed, resolved config, it is refused
(``CellMismatch``) and recomputed once deleted. Left out: where a run writes or caches (its
``run_dir``, the demo cache, the folder ``init=auto`` searches), its thread count and its logging,
none of which changes what it computes.
"""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

__all__ = ["VOLATILE", "NEUTRAL", "result_config"]

#: dotted keys that do not shape a run's result
VOLATILE = ("run_dir", "threads", "resume", "log", "demos.cache_dir", "pretrain.search_dir",
            "data.cache_dir", "data.num_workers", "train.activation_checkpointing",
            "train.check_finite_every_step")
#: keys added to the configs later -> the value that reproduces the runs from before them
NEUTRAL = {"train.accumulate": 1, "train.tactile_weighting": "velocity"}


def result_config(cfg: DictConfig, *, drop: tuple[str, ...] = VOLATILE,
                  neutral: dict | None = None) -> dict:
    """``cfg`` resolved into a plain dict, without the :data:`VOLATILE` keys and the
    :data:`NEUTRAL` ones at their neutral value (JSON-able)."""
    cfg = cfg.copy()
    OmegaConf.set_struct(cfg, False)
    neutral = NEUTRAL if neutral is None else neutral
    drop = (*drop, *(k for k, v in neutral.items() if OmegaConf.select(cfg, k) == v))
    for dotted in drop:
        *parents, leaf = dotted.split(".")
        node = cfg
        for p in parents:
            node = node.get(p) if isinstance(node, DictConfig) else None
        if isinstance(node, DictConfig) and leaf in node:
            del node[leaf]  # before resolving: run_dir's ${now:...} is never evaluated
    return OmegaConf.to_container(cfg, resolve=True)
