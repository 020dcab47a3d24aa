"""The benchmark suite's report: ``report.json``, ``report.md`` and ``report.png`` from its cells.

Per task and policy, each split's **score** is the task's headline measure (its
:attr:`~ttp_rl.envs.task_spec.TaskSpec.score`: the success rate with a 95% Wilson interval, or an
``info`` metric such as Peeling's ``peeled_cm`` with a 95% Student-t interval), pooled over the
training seeds' episodes; every other metric is kept beside it.

Per category (the paper's "fine-grained", "contact-rich & fragile", "vision defect"), the
**task progress** of a policy is its score divided by the scripted expert's score on the same
episodes, averaged over the category's tasks: the paper reports real-robot task progress, which
a simulator cannot grade by hand, so the expert that solves the task stands for full progress
(this is the normalisation, and the report says so). Its 95% interval is a percentile bootstrap
over episodes (each task's policy and expert episodes resampled, 2000 draws, seeded): the
spread of the evaluation, not of training seeds.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = ["build_report", "write_report", "write_files", "markdown", "plot", "format_score",
           "incomplete_note"]

EXPERT = "expert"
BOOTSTRAP_DRAWS = 2000
#: the paired comparisons the paper's claims rest on: touch vs none, pre-training vs scratch,
#: and the task's own test (the expert with touch vs zeroed)
PAIRS = (("ttp", "blind"), ("ttp", "ttp_scratch"), ("expert", "expert_blind"))


def _paired(a: Sequence[dict], b: Sequence[dict], score: str, where: str) -> dict:
    """Two policies on the same episodes (seed order): McNemar's exact test on success, and
    for a metric score the paired difference A - B with its 95% t interval
    (:func:`ttp_rl.envs.compare.compare_episodes`)."""
    from ttp_rl.envs.compare import compare_episodes

    try:
        c = compare_episodes(a, b, where=where)
    except ValueError as err:
        raise ValueError(f"{where}: the two policies did not run the same episodes ({err})") \
            from None
    out = {"n": c["n"], "a_only": c["a_only"], "b_only": c["b_only"],
           "success_difference": c["difference"], "mcnemar_p": c["mcnemar_p"]}
    if score != "success":
        out["score_difference"] = c["metrics"][score]["difference"]
    return out


def _values(rows: Sequence[dict], score: str, where: str) -> list[float]:
    if score == "success":
        return [float(bool(r["success"])) for r in rows]
    missing = [i for i, r in enumerate(rows) if score not in r]
    if missing:
        raise KeyError(f"{where}: episode(s) {missing[:5]} have no {score!r} (the task's score); "
                       f"the evaluation did not record it")
    return [float(r[score]) for r in rows]


def _interval(values: Sequence[float], score: str) -> dict:
    from ttp_rl.envs.evaluate import mean_interval, wilson_interval

    if score == "success":
        return wilson_interval(int(sum(values)), len(values))
    return mean_interval(values)


def _progress(pairs: Mapping[str, tuple[list[float], list[float]]], seed: int = 0) -> dict | None:
    """Mean over tasks of policy mean / expert mean, with a percentile bootstrap interval; a
    task whose expert scored 0 cannot normalise and is left out (``tasks`` names those used)."""
    import numpy as np

    used = [name for name, (_, e) in pairs.items() if e and sum(e) > 0]
    pairs = [(np.asarray(pairs[n][0]), np.asarray(pairs[n][1])) for n in used]
    if not pairs:
        return None
    point = float(np.mean([p.mean() / e.mean() for p, e in pairs]))
    rng = np.random.default_rng(seed)
    draws = np.zeros(BOOTSTRAP_DRAWS)
    for p, e in pairs:
        pm = p[rng.integers(0, len(p), (BOOTSTRAP_DRAWS, len(p)))].mean(1)
        em = e[rng.integers(0, len(e), (BOOTSTRAP_DRAWS, len(e)))].mean(1)
        draws += np.divide(pm, em, out=np.zeros_like(pm), where=em > 0)
    draws /= len(pairs)
    low, high = np.quantile(draws, [0.025, 0.975])
    return {"mean": point, "low": float(low), "high": float(high), "tasks": used}


def build_report(records: Sequence[Mapping], *, tasks: Mapping[str, Mapping],
                 settings: Mapping) -> dict:
    """The report's content from the cells' records (:func:`ttp_rl.suite.cells.run_cells`).

    Args:
        records: each with ``task``, ``policy``, ``seed``, ``wall_s`` and ``result``:
            ``{"report": an evaluation report with per_episode rows, "train": {...} or None}``.

    Keyword Args:
        tasks: task name -> ``{"category", "score", "paper_task"}``.
        settings: the suite's settings (recorded as they are).
    """
    from ttp_rl.envs.compare import numeric_entries
    from ttp_rl.envs.evaluate import mean_interval

    per_task: dict = {}
    rows: dict = {}  # (task, policy, split) -> episodes pooled over seeds
    for rec in records:
        task, policy = rec["task"], rec["policy"]
        if task not in tasks:
            raise KeyError(f"cell {task}/{policy}: task {task!r} is not among {sorted(tasks)}")
        entry = per_task.setdefault(task, {**tasks[task], "policies": {}})
        pol = entry["policies"].setdefault(policy, {"seeds": [], "wall_s": [], "train_steps": [],
                                                    "splits": {}})
        pol["seeds"].append(rec["seed"])
        pol["wall_s"].append(round(float(rec["wall_s"]), 1))
        train = rec["result"].get("train")
        pol["train_steps"].append(train.get("steps") if train else None)
        for split, body in rec["result"]["report"]["splits"].items():
            rows.setdefault((task, policy, split), []).extend(body["per_episode"])
    for (task, policy, split), episodes in rows.items():
        score = per_task[task]["score"]
        values = _values(episodes, score, f"task {task}, policy {policy}, split {split}")
        metrics = {name: mean_interval([float(r[name]) for r in episodes])
                   for name in numeric_entries(episodes, exclude=("traj_id", "seed"))}
        per_task[task]["policies"][policy]["splits"][split] = {
            "score": _interval(values, score), "values": values, "metrics": metrics,
            "success_rate": _interval([float(bool(r["success"])) for r in episodes], "success"),
            "episodes": episodes,  # every episode's outcome and metrics, seeds in order
        }
    for name, entry in per_task.items():
        entry["paired"] = {}
        for a, b in PAIRS:
            pol = entry["policies"]
            if a not in pol or b not in pol:
                continue
            entry["paired"][f"{a}_vs_{b}"] = {
                split: _paired(pol[a]["splits"][split]["episodes"],
                               pol[b]["splits"][split]["episodes"], entry["score"],
                               f"task {name}, {a} vs {b}, split {split}")
                for split in pol[a]["splits"] if split in pol[b]["splits"]}
    categories: dict = {}
    for cat in sorted({t["category"] for t in per_task.values()}):
        members = [n for n, t in per_task.items() if t["category"] == cat]
        categories[cat] = {"tasks": members, "policies": {}}
        policies = sorted({p for n in members for p in per_task[n]["policies"]})
        for policy in policies:
            by_split = {}
            for split in ("id", "ood"):
                pairs = {}
                for n in members:
                    pol = per_task[n]["policies"]
                    if (policy in pol and EXPERT in pol and split in pol[policy]["splits"]
                            and split in pol[EXPERT]["splits"]):
                        pairs[n] = (pol[policy]["splits"][split]["values"],
                                    pol[EXPERT]["splits"][split]["values"])
                by_split[split] = _progress(pairs)
            categories[cat]["policies"][policy] = by_split
    revisions = sorted({str((rec.get("code") or {}).get("revision")) for rec in records})
    return {"settings": dict(settings), "tasks": per_task, "categories": categories,
            "code_revisions": revisions,
            "progress_normalised_by": "the scripted expert's score on the same episodes"}


def format_score(iv: Mapping | None, score: str) -> str:
    """A score with its interval: a rate in % for success, else 2 decimals (``-``: none)."""
    if iv is None:
        return "-"
    if score == "success":
        return f"{100 * iv['mean']:.0f}% ({100 * iv['low']:.0f}-{100 * iv['high']:.0f})"
    return f"{iv['mean']:.2f} ({iv['low']:.2f}-{iv['high']:.2f})"


def incomplete_note(settings: Mapping) -> list[str]:
    """A report's warning lines when it was built from part of its cells (``report_only``)."""
    cells = settings.get("cells") or {}
    if not cells.get("missing"):
        return []
    return [f"**Incomplete: {cells['finished']} of {cells['total']} cells finished** (a report "
            f"of the work so far); not yet run: {', '.join(cells['missing'])}.", ""]


def markdown(report: Mapping) -> str:
    """The report in the paper's layout: per task the raw score, per category the progress."""
    s = report["settings"]
    cpu = s.get("machine") or {}
    machine = f"; {cpu.get('cpu')} ({cpu.get('capability')}, {cpu.get('threads')} threads)" \
        if cpu else ""
    lines = ["# Benchmark suite", "",
             f"Seeds {s.get('seeds')}, {s.get('episodes')} test episodes per split (eval seed "
             f"{s.get('eval_seed')}), init {s.get('init')}{machine}"
             + ("; a quick smoke run (suite.quick=true), not a measurement" if s.get("quick")
                else ""), "", *incomplete_note(s),
             f"Code of the cells (git revisions; None: not recorded): "
             f"{', '.join(r[:7] if r != 'None' else r for r in report.get('code_revisions', []))}",
             "", "## Per task", ""]
    for name, task in report["tasks"].items():
        score = task["score"]
        what = "success rate, 95% Wilson" if score == "success" else f"{score}, 95% Student-t"
        lines += [f"### {name} ({task['category']}; {what})", "",
                  "| policy | ID | OOD | training steps | wall time per cell |", "|---|---|---|---|---|"]
        for policy, pol in task["policies"].items():
            cells = [format_score(pol["splits"].get(sp, {}).get("score"), score) for sp in ("id", "ood")]
            steps = ", ".join("-" if x is None else str(x) for x in pol["train_steps"])
            wall = ", ".join(f"{w / 60:.1f} min" for w in pol["wall_s"])
            lines.append(f"| {policy} | {cells[0]} | {cells[1]} | {steps} | {wall} |")
        for pair, by_split in task.get("paired", {}).items():
            a, b = pair.split("_vs_")
            cells = []
            for split, c in by_split.items():
                cell = (f"{split.upper()}: {c['a_only']} episodes only {a} solved, {c['b_only']} "
                        f"only {b} (McNemar p = {c['mcnemar_p']:.3g})")
                if "score_difference" in c:
                    cell += f", {score} {a} - {b} = {format_score(c['score_difference'], score)}"
                cells.append(cell)
            lines.append(f"- {a} vs {b}, paired on the same episodes: " + "; ".join(cells))
        lines.append("")
    lines += ["## Per category: task progress", "",
              f"A policy's score divided by {report['progress_normalised_by']}, averaged over the "
              "category's tasks; 95% percentile bootstrap over episodes.", "",
              "A task whose expert scored 0 on a split cannot normalise it and is left out.", "",
              "| category | policy | ID | OOD | tasks (ID) |", "|---|---|---|---|---|"]
    for cat, body in report["categories"].items():
        for policy, by_split in body["policies"].items():
            cells = [format_score(by_split[sp], "success") for sp in ("id", "ood")]
            used = (by_split["id"] or {}).get("tasks", [])
            lines.append(f"| {cat} | {policy} | {cells[0]} | {cells[1]} | "
                         f"{len(used)} of {len(body['tasks'])}: {', '.join(used) or '-'} |")
    return "\n".join(lines) + "\n"


def plot(report: Mapping, path: str | os.PathLike) -> None:
    """``report.png``: per task, the policies' scores side by side (ID and OOD), with intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(report["tasks"])
    cols = min(3, len(names))
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names):
        task = report["tasks"][name]
        policies = list(task["policies"])
        for j, split in enumerate(("id", "ood")):
            means, errs = [], [[], []]
            for p in policies:
                iv = task["policies"][p]["splits"].get(split, {}).get("score")
                m = iv["mean"] if iv else math.nan
                means.append(m)
                # Wilson's bounds can sit a rounding error inside a 0 or 1 rate
                errs[0].append(max(0.0, m - iv["low"]) if iv else 0.0)
                errs[1].append(max(0.0, iv["high"] - m) if iv else 0.0)
            x = [i + (j - 0.5) * 0.38 for i in range(len(policies))]
            ax.bar(x, means, width=0.36, yerr=errs, capsize=2, label=split.upper())
        ax.set_xticks(range(len(policies)), policies, rotation=30, ha="right", fontsize=7)
        ax.set_title(f"{name} ({task['score']})", fontsize=9)
        ax.tick_params(axis="y", labelsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_files(report: Mapping, out_dir: str | os.PathLike, *, stem: str, md, png
                ) -> dict[str, Path]:
    """``<stem>.json`` (the report), ``<stem>.md`` (``md(report)``) and ``<stem>.png``
    (``png(report, path)``) in ``out_dir``, each written atomically (a killed run leaves the
    previous file or the new one, never half of one)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / f"{stem}.{k}" for k in ("json", "md", "png")}
    for kind, text in (("json", json.dumps(report, indent=2) + "\n"), ("md", md(report))):
        tmp = out / f"{stem}.tmp.{kind}"
        tmp.write_text(text)
        os.replace(tmp, paths[kind])
    tmp = out / f"{stem}.tmp.png"
    png(report, tmp)
    os.replace(tmp, paths["png"])
    return paths


def write_report(report: Mapping, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``report.json``, ``report.md`` and ``report.png`` (each atomically) into ``out_dir``."""
    return write_files(report, out_dir, stem="report", md=markdown, png=plot)
