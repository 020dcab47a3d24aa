"""The paper's pre-training ablations and data scaling, scored on a held-out test split.

    python recipes/ablate_pretrain.py                        # 4 variants + 3 data fractions, 3 seeds
    python recipes/ablate_pretrain.py seeds=[0] variants=[full,neither] fractions=[1.0]
    python recipes/ablate_pretrain.py ablate.quick=true out_dir=outputs/ablate_quick   # smoke run

Cells (:mod:`ttp_rl.suite.cells`): every variant of ``variants`` (``full``, ``no_tacpred``: no
tactile expert, ``no_mpg``, ``neither``; :data:`ttp_rl.suite.ablation.VARIANTS`) on all the data,
and the full model at every fraction of ``fractions`` of the training episodes, each per seed of
``seeds``: one ``recipes/pretrain_bc.py`` run in ``<out_dir>/<variant>/data<fraction>-seed<S>/run``
with exactly ``steps`` steps (no time budget: every cell trains the same whatever the machine's
load), ``data.test_fraction=test_fraction`` and ``resume=true`` (a killed cell continues from its
last checkpoint). Each is scored once, after training, on the test split: the same held-out
episodes for every cell and seed, which no tuning looked at. A finished cell is never
recomputed; a cell of other settings is refused, naming both.

Writes ``<out_dir>/ablation.json``, ``ablation.md`` (the variants' and the data scaling's tables:
MPJPE, PA-MPJPE, MPJAE, PA-MPJAE, the touch error, mean over seeds with a 95% t interval) and
``ablation.png`` (error vs data fraction); the last line printed is one JSON object naming them.
``ablate.report_only=true`` writes them from the cells finished so far, computing none.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _config_check import check_overrides  # noqa: E402

log = logging.getLogger("ablate_pretrain")
CONFIG_DIR = Path(__file__).resolve().parent / "config"


def cells_of(cfg: DictConfig) -> list:
    """The variants at fraction 1.0, then the full model's other fractions; per seed."""
    from ttp_rl.suite.ablation import VARIANTS
    from ttp_rl.suite.cells import Cell

    unknown = [v for v in cfg.variants if v not in VARIANTS]
    bad = [f for f in cfg.fractions if not 0.0 < float(f) <= 1.0]
    if unknown or bad:
        raise SystemExit(f"variants={list(cfg.variants)} fractions={list(cfg.fractions)}: "
                         f"unknown variants {unknown} (expected some of {list(VARIANTS)}), "
                         f"fractions outside (0, 1] {bad}")
    pairs = [(str(v), 1.0) for v in cfg.variants]
    pairs += [("full", float(f)) for f in cfg.fractions if float(f) != 1.0]
    return [Cell(v, f"data{f:g}", int(s)) for v, f in pairs for s in cfg.seeds]


def cell_overrides(cfg: DictConfig, variant: str, fraction: float) -> list[str]:
    """pretrain_bc.py's overrides of a cell (without its run_dir and seed)."""
    from ttp_rl.suite.ablation import VARIANTS

    mpg, tac = VARIANTS[variant]
    steps, extra = int(cfg.steps), [str(o) for o in cfg.pretrain]
    if cfg.ablate.quick:
        steps = int(cfg.ablate.quick_budget.steps)
        extra = [*map(str, cfg.ablate.quick_budget.pretrain), *extra]
    out = [f"model.mpg={str(mpg).lower()}", f"model.tactile_expert={str(tac).lower()}",
           f"data.fraction={fraction}", f"data.test_fraction={float(cfg.test_fraction)}",
           # a checkpoint every 100 steps: a killed cell loses at most 100 steps (resume=true)
           f"train.steps={steps}", "train.time_budget_s=null",
           f"train.checkpoint_every={min(100, steps)}",
           f"eval.batches={int(cfg.validation_batches)}", "resume=true", *extra]
    if cfg.threads:
        out.append(f"threads={int(cfg.threads)}")
    return out


def data_identity(pretrain_cfg: DictConfig) -> str:
    """What the cells train on, from pretrain_bc's composed config: its ``data.path``, else the
    embedded corpus's name (:func:`ttp_rl.data.corpus.corpus_name` of ``data.mix``: a new
    corpus version is new cells)."""
    from ttp_rl.data.corpus import corpus_name

    if pretrain_cfg.data.path is not None:
        return str(pretrain_cfg.data.path)
    return f"corpus:{corpus_name(dict(pretrain_cfg.data.mix))}"


def run(cfg: DictConfig) -> dict:
    """Run (or resume) the ablations from a composed config; returns the report."""
    import pretrain_bc
    from _cell_config import result_config
    from hydra import compose

    from ttp_rl.suite.ablation import build_ablation_report, write_ablation_report
    from ttp_rl.suite.cells import CellStore, completeness, finished_records, run_cells
    from ttp_rl.train.precision import cpu_info

    if not 0.0 < float(cfg.test_fraction) < 1.0:
        raise SystemExit(f"test_fraction={cfg.test_fraction!r}: the ablations are scored on a "
                         "held-out test split, so it must be in (0, 1)")
    cells = cells_of(cfg)

    def parse(cell):
        return cell.task, float(cell.policy.removeprefix("data"))

    data = data_identity(compose("pretrain_bc", overrides=[str(o) for o in cfg.pretrain]))

    def settings(cell) -> dict:  # the corpus's name and the composed config: a new corpus or a
        # changed default is new cells (recipes/_cell_config.py)
        overrides = cell_overrides(cfg, *parse(cell))
        composed = compose("pretrain_bc", overrides=[*overrides, f"seed={cell.seed}"])
        return {"data": data, "config": result_config(composed)}

    def compute(cell, folder: Path) -> dict:
        variant, fraction = parse(cell)
        pcfg = compose("pretrain_bc", overrides=[*cell_overrides(cfg, variant, fraction),
                                                 f"seed={cell.seed}", f"run_dir={folder / 'run'}"])
        m = pretrain_bc.run(pcfg)
        return {"variant": variant, "fraction": fraction, "test": m["test"],
                "final_val": m["final"], "steps": m["steps"], "test_samples": m["test_samples"],
                "train_samples": m["train_samples"], "run_dir": str(folder / "run")}

    store = CellStore(cfg.out_dir)
    if cfg.ablate.report_only:  # the work so far: the finished cells, nothing computed
        records, missing = finished_records(cells, store=store, settings=settings)
    else:
        records = run_cells(cells, store=store, compute=compute, settings=settings,
                            desc="ablations")
        missing = []
    report = build_ablation_report(records, settings={
        "variants": list(cfg.variants), "fractions": [float(f) for f in cfg.fractions],
        "seeds": [int(s) for s in cfg.seeds], "test_fraction": float(cfg.test_fraction),
        "steps": int(cfg.ablate.quick_budget.steps if cfg.ablate.quick else cfg.steps),
        "quick": bool(cfg.ablate.quick), "pretrain": [str(o) for o in cfg.pretrain],
        "data": data, "cells": completeness(cells, missing),
        "machine": cpu_info()})
    paths = write_ablation_report(report, cfg.out_dir)
    sys.stdout.write(json.dumps({k: str(v) for k, v in paths.items()}) + "\n")
    return report


@hydra.main(config_path="config", config_name="ablate_pretrain", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    log.info("ablation config:\n%s", OmegaConf.to_yaml(cfg))
    run(cfg)


if __name__ == "__main__":
    check_overrides(sys.argv[1:], CONFIG_DIR / "ablate_pretrain.yaml")
    main()
