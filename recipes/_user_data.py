"""A user's own dataset in the recipes: ``data.path`` (checked first) and, for a dataset in a
robot's native units, ``data.embodiment`` + ``data.tactile`` (read through
:class:`ttp_rl.data.native.NativeView`). Shared by ``pretrain_bc.py`` and ``posttrain.py``."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

__all__ = ["native_mapping", "checked_dataset"]


def native_mapping(d: DictConfig) -> dict | None:
    """``data.embodiment`` (+ ``data.tactile``): the mapping of a native LeRobot dataset, or None."""
    if d.get("embodiment") is None:
        return None
    tactile = OmegaConf.to_container(d.tactile, resolve=True) if d.get("tactile") else {}
    return {"embodiment": str(d.embodiment), "tactile": tactile}


def checked_dataset(d: DictConfig) -> Path:
    """``data.path``, after the dataset check (as mapped, for a native dataset); a missing folder
    or a problem ends the run naming them."""
    from ttp_rl.data.check import check_dataset

    root = Path(d.path).expanduser()
    if not root.is_dir():
        raise SystemExit(f"data.path={str(root)!r}: no such directory (expected a LeRobot dataset)")
    problems = check_dataset(root, native=native_mapping(d))
    if problems:
        lines = "\n  ".join(str(p) for p in problems[:20])
        more = f"\n  ... and {len(problems) - 20} more" if len(problems) > 20 else ""
        raise SystemExit(f"data.path={str(root)!r} fails the dataset check:\n  {lines}{more}\n"
                         f"(run: python -m ttp_rl.data.check {root})")
    return root
