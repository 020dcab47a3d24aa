"""Check command-line overrides against a recipe's config before Hydra runs, with suggestions.

Hydra rejects an unknown key (``Key 'mgp' is not in struct``) but names no alternative; this check
runs first and says ``did you mean 'model.mpg'?`` from the keys the config really has.
"""

from __future__ import annotations

import difflib
import sys
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

__all__ = ["check_overrides", "config_keys"]


def config_keys(cfg: DictConfig, prefix: str = "") -> list[tuple[str, bool]]:
    """Every dotted key of ``cfg`` with whether it is a leaf (values are not resolved)."""
    out = []
    for k, v in cfg.items_ex(resolve=False):
        name = f"{prefix}{k}"
        is_node = isinstance(v, DictConfig)
        out.append((name, not is_node))
        if is_node:
            out.extend(config_keys(v, prefix=f"{name}."))
    return out


def _compose(config_file: Path, argv: list[str]) -> DictConfig:
    """The config as Hydra composes it (its defaults list, with the config groups that ``argv``
    selects, e.g. ``task=SoftHard``); a config without a defaults list is read as is."""
    cfg = OmegaConf.load(config_file)
    if "defaults" not in cfg:
        return cfg
    from hydra import compose, initialize_config_dir

    root = config_file.parent
    groups = [a for a in argv if "=" in a and not a.startswith(("-", "+", "~"))
              and (root / a.split("=", 1)[0]).is_dir()]
    with initialize_config_dir(str(root.resolve()), version_base=None):
        try:
            return compose(config_file.stem, overrides=groups)
        except Exception as err:  # an unknown group option: Hydra's message lists the options
            sys.exit(f"{err}\n(config groups are the folders of {root})")


def check_overrides(argv: list[str], config_file: Path) -> None:
    """Exit with a clear message if an override names a key the config does not have.

    ``+key=value`` (Hydra's "add"), ``~key`` (delete) and ``hydra.*`` / ``--flags`` are left to
    Hydra.
    """
    cfg = _compose(Path(config_file), argv)
    pairs = config_keys(cfg)
    known = {k for k, _ in pairs}
    leaves = [k for k, leaf in pairs if leaf]
    bad = []
    for arg in argv:
        if arg.startswith(("-", "+", "~")) or "=" not in arg:
            continue
        key = arg.split("=", 1)[0]
        if key.startswith("hydra.") or key in known:
            continue
        close = difflib.get_close_matches(key, leaves, n=3, cutoff=0.6)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        bad.append(f"unknown config key {key!r} in override {arg!r}{hint}")
    if bad:
        sys.exit("\n".join(bad) + f"\n(keys are defined in {config_file})")
