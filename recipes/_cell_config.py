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

__all__ = ["VOLATILE", "result_config"]

#: dotted keys that do not shape a run's result
VOLATILE = ("run_dir", "threads", "resume", "log", "demos.cache_dir", "pretrain.search_dir",
            "data.cache_dir", "data.num_workers")


def result_config(cfg: DictConfig, *, drop: tuple[str, ...] = VOLATILE) -> dict:
    """``cfg`` resolved into a plain dict, without the :data:`VOLATILE` keys (JSON-able)."""
    cfg = cfg.copy()
    OmegaConf.set_struct(cfg, False)
    for dotted in drop:
        *parents, leaf = dotted.split(".")
        node = cfg
        for p in parents:
            node = node.get(p) if isinstance(node, DictConfig) else None
        if isinstance(node, DictConfig) and leaf in node:
            del node[leaf]  # before resolving: run_dir's ${now:...} is never evaluated
    return OmegaConf.to_container(cfg, resolve=True)
