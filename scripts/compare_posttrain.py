"""Post-train TTP, TTP from scratch and the tactile-blind variant over several training seeds and
compare them on the same test episodes, ID and OOD, paired.

    python scripts/compare_posttrain.py                      # PlugIn, seeds 0 1 2 (about 1.5 h)
    python scripts/compare_posttrain.py --task SoftHard --seeds 0 1 --jobs 1
    python scripts/compare_posttrain.py --out outputs/compare/PlugIn --summarize-only

Each (variant, seed) is one ``recipes/posttrain.py task=TASK seed=S`` run (``ttp``: the
pre-trained init, ``init=auto`` unless ``--init``; ``scratch``: ``init=none``; ``blind``:
``tactile=false`` with the pre-trained init) in ``OUT/<variant>-seed<S>/``; a run whose
``metrics.json`` exists is not run again, so a killed comparison resumes where it stopped. Every
run trains exactly ``train.steps`` steps (``train.time_budget_s=null``: the runs' step counts do
not depend on the machine's load, so ``--jobs 2`` changes their wall time, not their result)
and evaluates on the task config's ``eval.seed`` episodes: the same test episodes for every
policy; the training seed sets the initial heads, the data order and the flow noise.

The summary (``OUT/summary.json``, ``OUT/summary.md``, and the last line printed: one JSON
object) has per variant and split each seed's success rate with its 95% Wilson interval, the
mean and the spread (sample std, min, max) over seeds and the pooled rate over all seeds'
episodes; and for ``ttp`` vs ``blind`` and ``ttp`` vs ``scratch`` the paired McNemar exact test
per seed (:func:`ttp_rl.envs.compare.compare_reports` on the runs' ``eval_policy.json``) and
pooled over every (seed, episode) pair.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

log = logging.getLogger("compare_posttrain")

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {"ttp": ("init={init}",), "scratch": ("init=none",),
            "blind": ("init={init}", "tactile=false")}
PAIRS = (("ttp", "blind"), ("ttp", "scratch"))


def run_dir(out: Path, variant: str, seed: int) -> Path:
    return out / f"{variant}-seed{seed}"


def run_one(out: Path, task: str, variant: str, seed: int, *, init: str, threads: int | None,
            overrides: list[str]) -> Path:
    """One post-training run (skipped when its ``metrics.json`` exists); its run directory."""
    folder = run_dir(out, variant, seed)
    if (folder / "metrics.json").exists():
        log.info("%s: done before, reused", folder)
        return folder
    args = [sys.executable, str(ROOT / "recipes" / "posttrain.py"), f"task={task}",
            f"seed={seed}", f"run_dir={folder}", "train.time_budget_s=null",
            *(a.format(init=init) for a in VARIANTS[variant]), *overrides]
    if threads:
        args.append(f"threads={threads}")
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(folder / "posttrain.log", "w") as logfile:
        code = subprocess.call(args, cwd=ROOT, stdout=logfile, stderr=subprocess.STDOUT)
    if code != 0:
        raise RuntimeError(f"{' '.join(args)} exited with {code}; see {folder / 'posttrain.log'}")
    log.info("%s: %.0f s", folder, time.perf_counter() - t0)
    return folder


def _spread(rates: list[float]) -> dict:
    return {"mean": statistics.fmean(rates),
            "std": statistics.stdev(rates) if len(rates) > 1 else 0.0,
            "min": min(rates), "max": max(rates)}


def summarize(out: Path, variants: list[str], seeds: list[int]) -> dict:
    """The comparison's summary from the runs' ``eval_policy.json`` and ``metrics.json``."""
    from ttp_rl.envs.compare import compare_reports, mcnemar_exact
    from ttp_rl.envs.evaluate import wilson_interval

    reports = {(v, s): json.loads((run_dir(out, v, s) / "eval_policy.json").read_text())
               for v in variants for s in seeds}
    metrics = {(v, s): json.loads((run_dir(out, v, s) / "metrics.json").read_text())
               for v in variants for s in seeds}
    splits = list(reports[variants[0], seeds[0]]["splits"])
    table: dict = {}
    for v in variants:
        table[v] = {}
        for split in splits:
            per_seed = {s: reports[v, s]["splits"][split]["success_rate"] for s in seeds}
            episodes = [r for s in seeds for r in reports[v, s]["splits"][split]["per_episode"]]
            wins, total = sum(bool(r["success"]) for r in episodes), len(episodes)
            table[v][split] = {"per_seed": {str(s): r for s, r in per_seed.items()},
                               "over_seeds": _spread([r["mean"] for r in per_seed.values()]),
                               "pooled": wilson_interval(wins, total)}
        table[v]["train_steps"] = [metrics[v, s]["train"]["steps"] for s in seeds]
        table[v]["wall_s"] = [round(metrics[v, s]["wall_s"]) for s in seeds]
    paired: dict = {}
    for a, b in PAIRS:
        if a not in variants or b not in variants:
            continue
        entry: dict = {}
        for split in splits:
            per_seed, a_only, b_only = {}, 0, 0
            for s in seeds:
                c = compare_reports(reports[a, s], reports[b, s])["splits"][split]
                per_seed[str(s)] = {k: c[k] for k in ("a_only", "b_only", "mcnemar_p")}
                a_only, b_only = a_only + c["a_only"], b_only + c["b_only"]
            entry[split] = {"per_seed": per_seed, "pooled": {
                "a_only": a_only, "b_only": b_only, "mcnemar_p": mcnemar_exact(a_only, b_only)}}
        paired[f"{a}_vs_{b}"] = entry
    first = metrics[variants[0], seeds[0]]
    expert = {split: first.get(f"expert_{split}_success") for split in splits}
    return {"task": first["task"]["name"], "seeds": seeds, "variants": variants,
            "episodes_per_split": first["episodes_per_split"], "eval_seed": first["eval_seed"],
            "expert": expert, "table": table, "paired": paired}


def markdown(summary: dict) -> str:
    """The summary as the README's table (rates in %, per seed and over seeds)."""
    splits = list(summary["expert"])
    head = ("| policy | " + " | ".join(f"{s.upper()} per seed (95% Wilson) | {s.upper()} mean "
                                        f"+- std" for s in splits) + " |")
    lines = [head, "|" + "---|" * (1 + 2 * len(splits))]
    for v, row in summary["table"].items():
        cells = []
        for split in splits:
            seeds = row[split]["per_seed"].values()
            cells.append(", ".join(f"{100 * r['mean']:.0f} ({100 * r['low']:.0f}-"
                                   f"{100 * r['high']:.0f})" for r in seeds))
            o = row[split]["over_seeds"]
            cells.append(f"{100 * o['mean']:.1f} +- {100 * o['std']:.1f}")
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    for pair, entry in summary["paired"].items():
        for split in splits:
            p = entry[split]["pooled"]
            lines.append(f"\n{pair}, {split}: pooled over seeds, {p['a_only']} episodes only the "
                         f"first succeeds, {p['b_only']} only the second; McNemar exact p = "
                         f"{p['mcnemar_p']:.3g}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="PlugIn")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--init", default="auto", help="the pre-trained init of ttp and blind "
                        "(recipes/posttrain.py's init=; auto: the newest outputs/pretrain_bc run)")
    parser.add_argument("--out", type=Path, default=None,
                        help="the comparison's folder (default outputs/compare/<task>)")
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs at a time (each with threads = cores / jobs)")
    parser.add_argument("--summarize-only", action="store_true")
    parser.add_argument("overrides", nargs="*", help="extra recipes/posttrain.py overrides")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    out = args.out or ROOT / "outputs" / "compare" / args.task
    if not args.summarize_only:
        threads = max(1, (os.cpu_count() or 1) // args.jobs) if args.jobs > 1 else None
        todo = [(v, s) for s in args.seeds for v in args.variants]

        def job(item):
            return run_one(out, args.task, item[0], item[1], init=args.init, threads=threads,
                           overrides=list(args.overrides))

        if args.jobs > 1:  # the first alone: it collects the demos and the expert's report
            job(todo[0])
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            list(pool.map(job, todo))
    summary = summarize(out, list(args.variants), list(args.seeds))
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(markdown(summary))
    sys.stdout.write(markdown(summary))
    sys.stdout.write(json.dumps(summary) + "\n")
    return summary


if __name__ == "__main__":
    main()
