"""The benchmark suite: every task x policy x seed, post-trained and evaluated, in one command.

    python recipes/suite.py                                   # every task, 5 policies, seed 0
    python recipes/suite.py tasks=[PlugIn,Peeling] seeds=[0,1,2] "posttrain=['train.steps=300']"
    python recipes/suite.py suite.quick=true out_dir=outputs/suite_quick   # a smoke run

Cells (:mod:`ttp_rl.suite.cells`): per task, the scripted expert with its touch (``expert``) and
zeroed (``expert_blind``) once, and per training seed each trained policy: ``ttp`` (post-trained
from ``init``), ``ttp_scratch`` (``init=none``) and ``blind`` (``tactile=false`` from ``init``),
each one ``recipes/posttrain.py`` run in ``<out_dir>/<task>/<policy>-seed<S>/run`` with the
task's config, ``eval.seed=eval_seed`` and ``eval.episodes_per_split=episodes``: every policy
runs the same test episodes. A finished cell is never recomputed, so a killed suite started again
with the same settings resumes (a cell of other settings is refused, naming both). ``init=auto``
is resolved once, before any cell, and every trained cell starts from that checkpoint.

Writes ``<out_dir>/report.json`` (every episode's outcome and metrics), ``report.md`` (per task
the task's score with 95% intervals; per category the task progress, normalised by the scripted
expert on the same episodes: :mod:`ttp_rl.suite.report`) and ``report.png``; the last line
printed is one JSON object naming them. ``suite.report_only=true`` writes them from the cells
finished so far, computing none, and says which are missing. ``suite.quick=true`` runs every task at a smoke budget
(one demo of the task's length, 2 training steps, 1 evaluation episode a split of 24 steps, a
2-step pre-training into ``<out_dir>/pretrain_bc`` when ``init=auto`` finds none there).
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

log = logging.getLogger("suite")
CONFIG_DIR = Path(__file__).resolve().parent / "config"

#: a trained policy -> its posttrain.py overrides (``{init}``: the suite's resolved checkpoint)
TRAINED = {"ttp": ["tactile=true", "init={init}"], "ttp_scratch": ["tactile=true", "init=none"],
           "blind": ["tactile=false", "init={init}"]}


def task_names(cfg: DictConfig) -> list[str]:
    """``tasks``: ``all`` (every task config) or the list given, checked against the configs."""
    known = sorted(p.stem for p in (CONFIG_DIR / "task").glob("*.yaml"))
    if cfg.tasks == "all":
        return known
    names = [str(t) for t in cfg.tasks]
    unknown = [t for t in names if t not in known]
    if unknown:
        raise SystemExit(f"tasks={names}: {unknown} have no config under {CONFIG_DIR / 'task'} "
                         f"(known: {known})")
    return names


def budget(cfg: DictConfig) -> tuple[int, list[str]]:
    """(episodes per split, posttrain overrides of every cell) with quick's budget applied."""
    extra = [str(o) for o in cfg.posttrain]
    if not cfg.suite.quick:
        return int(cfg.episodes), extra
    q = cfg.suite.quick_budget
    return int(q.episodes), [*map(str, q.posttrain),
                             f"eval.max_episode_steps={int(q.max_episode_steps)}", *extra]


def compose_posttrain(overrides: list[str]) -> DictConfig:
    """posttrain.py's config, composed with ``overrides`` (inside this Hydra app)."""
    from hydra import compose

    return compose("posttrain", overrides=overrides)


def _cell_overrides(cfg, task: str, extra: list[str], episodes: int) -> list[str]:
    out = [f"task={task}", f"eval.seed={int(cfg.eval_seed)}",
           f"eval.episodes_per_split={episodes}", "eval.expert=false", *extra]
    if cfg.threads:
        out.append(f"threads={int(cfg.threads)}")
    return out


def resolve_suite_init(cfg: DictConfig, task: str, extra: list[str], episodes: int) -> str:
    """``init`` as the path every trained cell starts from (``none`` stays ``none``).

    ``init=auto`` is resolved once per suite directory and recorded in ``<out_dir>/init.json``:
    a resumed suite keeps its checkpoint even when a newer pre-training has appeared since."""
    from _posttrain_init import resolve_init

    if str(cfg.init) == "none" or not any(p in TRAINED for p in cfg.policies):
        return "none"
    recorded = Path(cfg.out_dir) / "init.json"
    if str(cfg.init) == "auto" and recorded.exists():
        path = json.loads(recorded.read_text())["checkpoint"]
        log.info("init=auto: this suite's checkpoint, %s (recorded in %s)", path, recorded)
        return path
    if str(cfg.init) == "auto" and cfg.suite.report_only:
        raise SystemExit(f"suite.report_only=true: {recorded} does not exist, so no cell of this "
                         f"suite has run yet (its first act is to record init=auto's checkpoint)")
    overrides = [*_cell_overrides(cfg, task, extra, episodes), f"init={cfg.init}"]
    if cfg.suite.quick:  # a smoke run pre-trains (or finds its pre-training) in its own folder
        overrides.append(f"pretrain.search_dir={Path(cfg.out_dir) / 'pretrain_bc'}")
    checkpoint, record = resolve_init(compose_posttrain(overrides))
    log.info("init: %s", record)
    if str(cfg.init) == "auto":
        recorded.parent.mkdir(parents=True, exist_ok=True)
        recorded.write_text(json.dumps({"checkpoint": str(checkpoint), "resolved": record}) + "\n")
    return str(checkpoint)


def cell_settings(cfg: DictConfig, cell, *, extra: list[str], episodes: int, init: str) -> dict:
    """What shapes a cell's result, hashed into its cache key (:func:`ttp_rl.suite.cells.cell_key`):
    the episodes, the evaluation seed, the checkpoint a trained cell starts from, the task's
    ``revision`` (``TaskSpec.revision``) and the composed posttrain config of its overrides
    (:func:`_cell_config.result_config`; an expert's: its task, eval and history settings), so a
    cell of a task redesigned or a default changed since is refused, not reused."""
    from _cell_config import result_config

    from ttp_rl.envs.tasks import get_task

    base = _cell_overrides(cfg, cell.task, extra, episodes)
    s = {"episodes": episodes, "eval_seed": int(cfg.eval_seed),
         "task_revision": int(get_task(cell.task).revision)}
    if cell.policy in TRAINED:
        s["init"] = init if "{init}" in " ".join(TRAINED[cell.policy]) else "none"
        variant = [o.format(init=init) for o in TRAINED[cell.policy]]
        s["config"] = result_config(compose_posttrain([*base, *variant, f"seed={cell.seed}"]))
    else:  # only the task's settings shape an expert's episodes
        full = result_config(compose_posttrain(base))
        s["config"] = {"task": full["task"], "eval": full["eval"],
                       "history": full["data"]["history"], "stride": full["data"]["stride"]}
    return s


def run(cfg: DictConfig) -> dict:
    """Run (or resume) the suite from a composed config; returns the report."""
    import posttrain

    from ttp_rl.envs.demo_cache import expert_report
    from ttp_rl.envs.evaluate import TouchZeroed, evaluate_policy
    from ttp_rl.envs.tasks import get_task
    from ttp_rl.suite.cells import (
        UNTRAINED,
        CellStore,
        completeness,
        finished_records,
        make_cells,
        run_cells,
    )
    from ttp_rl.suite.report import build_report, write_report
    from ttp_rl.train.precision import cpu_info

    unknown = [p for p in cfg.policies if p not in UNTRAINED and p not in TRAINED]
    if unknown:
        raise SystemExit(f"policies={list(cfg.policies)}: {unknown} unknown; expected some of "
                         f"{[*UNTRAINED, *TRAINED]}")
    out = Path(cfg.out_dir)
    tasks = task_names(cfg)
    episodes, extra = budget(cfg)
    init = resolve_suite_init(cfg, tasks[0], extra, episodes)
    cells = make_cells(tasks, list(cfg.policies), [int(s) for s in cfg.seeds])

    def settings(cell) -> dict:
        return cell_settings(cfg, cell, extra=extra, episodes=episodes, init=init)

    def compute(cell, folder: Path) -> dict:
        base = _cell_overrides(cfg, cell.task, extra, episodes)
        if cell.policy in UNTRAINED:
            pcfg = compose_posttrain(base)
            spec = get_task(cell.task)
            env_kwargs = posttrain.env_kwargs(pcfg.task, rgb=False, history=pcfg.data.history,
                                              stride=pcfg.data.stride,
                                              max_episode_steps=pcfg.eval.max_episode_steps)
            expert_kwargs = posttrain._expert_kwargs(pcfg.task)
            if cell.policy == "expert":  # shared with posttrain.py's cache
                report = expert_report(spec.name, episodes=episodes, seed=int(cfg.eval_seed),
                                       env_kwargs=env_kwargs, expert_kwargs=expert_kwargs,
                                       cache_dir=pcfg.demos.cache_dir)
            else:
                def make():
                    expert = spec.make_expert(seed=int(cfg.eval_seed), embodiment=spec.embodiment,
                                              **expert_kwargs)
                    return TouchZeroed(expert, touch_info=spec.touch_info)

                report = evaluate_policy(make, splits=spec.splits, episodes=episodes,
                                         seed=int(cfg.eval_seed), metrics=spec.metrics,
                                         env_kwargs=env_kwargs)
            return {"report": report, "train": None}
        variant = [o.format(init=init) for o in TRAINED[cell.policy]]
        pcfg = compose_posttrain([*base, *variant, f"seed={cell.seed}",
                                  f"run_dir={folder / 'run'}"])
        m = posttrain.run(pcfg)
        report = json.loads((folder / "run" / "eval_policy.json").read_text())
        return {"report": report, "train": m["train"], "init": m["init"],
                "run_dir": str(folder / "run"), "posttrain_wall_s": m["wall_s"]}

    store = CellStore(out)
    if cfg.suite.report_only:  # the work so far: the finished cells, nothing computed
        records, missing = finished_records(cells, store=store, settings=settings)
    else:
        records, missing = run_cells(cells, store=store, compute=compute, settings=settings), []
    meta = {name: {"category": get_task(name).category, "score": get_task(name).score,
                   "paper_task": get_task(name).paper_task} for name in tasks}
    report = build_report(records, tasks=meta, settings={
        "tasks": tasks, "policies": list(cfg.policies), "seeds": [int(s) for s in cfg.seeds],
        "episodes": episodes, "eval_seed": int(cfg.eval_seed), "init": init,
        "quick": bool(cfg.suite.quick), "posttrain": extra,
        "cells": completeness(cells, missing), "machine": cpu_info()})
    paths = write_report(report, out)
    sys.stdout.write(json.dumps({k: str(v) for k, v in paths.items()}) + "\n")
    return report


@hydra.main(config_path="config", config_name="suite", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    log.info("suite config:\n%s", OmegaConf.to_yaml(cfg))
    run(cfg)


if __name__ == "__main__":
    check_overrides(sys.argv[1:], CONFIG_DIR / "suite.yaml")
    main()
