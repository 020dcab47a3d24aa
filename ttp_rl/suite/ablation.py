"""The pre-training ablations' report: the paper's Table (full, w/o tactile prediction, w/o MPG,
neither) and its data scaling, from the cells of ``recipes/ablate_pretrain.py``.

Each cell is one pre-training (a variant at a data fraction, one seed) scored once, after
training, on the held-out test split (``data.test_fraction``: the same episodes for every cell,
which no tuning looked at). Per (variant, fraction) every metric is the mean over seeds with a
95% Student-t interval over seeds (the spread of training, ``n`` = the seeds), and each seed's
value is kept. The paper's numbers (its H-Tac test set, a 2B model) are quoted beside them for
the order they show, not as values to match: MPJPE 23.57 full < 24.55 w/o tactile prediction <
24.76 w/o MPG < 25.59 neither; 33.19 with 10% of the data.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = ["VARIANTS", "METRICS", "PAPER_MPJPE", "build_ablation_report", "ablation_markdown",
           "plot_scaling", "write_ablation_report"]

#: variant -> (model.mpg, model.tactile_expert), in the paper's order
VARIANTS: dict[str, tuple[bool, bool]] = {
    "full": (True, True), "no_tacpred": (True, False), "no_mpg": (False, True),
    "neither": (False, False),
}
LABELS = {"full": "full", "no_tacpred": "w/o tactile prediction", "no_mpg": "w/o MPG",
          "neither": "w/o both"}
#: the scores, lower is better (ttp_rl.eval.pretrain.evaluate_pretraining's names)
METRICS = ("mpjpe", "pa_mpjpe", "mpjae", "pa_mpjae", "tactile_error")
#: the paper's hand-motion MPJPE (mm) on H-Tac, by variant or data fraction
PAPER_MPJPE = {("full", 1.0): 23.57, ("no_tacpred", 1.0): 24.55, ("no_mpg", 1.0): 24.76,
               ("neither", 1.0): 25.59, ("full", 0.1): 33.19}


def build_ablation_report(records: Sequence[Mapping], *, settings: Mapping) -> dict:
    """``{"settings", "rows": [{variant, fraction, seeds, metrics: {name: {mean, low, high, n,
    per_seed}}, steps, wall_s}]}`` from cell records whose ``result`` holds ``variant``,
    ``fraction`` and ``test`` (the test split's metrics; ``None`` raises naming the cell)."""
    from ttp_rl.envs.evaluate import mean_interval

    groups: dict = {}
    for rec in records:
        res = rec["result"]
        if not res.get("test"):
            raise KeyError(f"cell {res['variant']} @ {res['fraction']}, seed {rec['seed']}: no "
                           f"test metrics (was data.test_fraction > 0 and the data human?)")
        groups.setdefault((res["variant"], float(res["fraction"])), []).append((rec, res))
    rows = []
    for (variant, fraction), members in groups.items():
        members.sort(key=lambda m: m[0]["seed"])
        metrics = {}
        for name in METRICS:
            values = [float(res["test"][name]) for _, res in members if name in res["test"]]
            if values:
                metrics[name] = {**mean_interval(values), "per_seed": values}
        rows.append({"variant": variant, "fraction": fraction,
                     "seeds": [rec["seed"] for rec, _ in members], "metrics": metrics,
                     "steps": [res.get("steps") for _, res in members],
                     "wall_s": [round(float(rec["wall_s"]), 1) for rec, _ in members],
                     "paper_mpjpe": PAPER_MPJPE.get((variant, fraction))})
    order = list(VARIANTS)
    rows.sort(key=lambda r: (order.index(r["variant"]), r["fraction"]))
    return {"settings": dict(settings), "rows": rows}


def _cell(iv: Mapping | None) -> str:
    if iv is None:
        return "-"
    if iv["n"] == 1:
        return f"{iv['mean']:.4g}"
    return f"{iv['mean']:.4g} ({iv['low']:.4g}-{iv['high']:.4g})"


def ablation_markdown(report: Mapping) -> str:
    """Two tables: the variants at the full data, and the full model's data scaling."""
    from ttp_rl.suite.report import incomplete_note

    s = report["settings"]
    head = ("| {} | " + " | ".join(m.upper().replace("_", "-") for m in METRICS)
            + " | paper MPJPE | steps |")
    sep = "|---" * (len(METRICS) + 3) + "|"
    lines = ["# Pre-training ablations", "",
             f"Seeds {s.get('seeds')}; scored on the held-out test split (data.test_fraction="
             f"{s.get('test_fraction')}); mean over seeds (95% t interval over seeds); lower is "
             "better. The paper's MPJPE (H-Tac, 2B model) is quoted for its order."
             + (" A quick smoke run (ablate.quick=true), not a measurement." if s.get("quick")
                else ""), "", *incomplete_note(s), "## Variants (all the data)", "",
             head.format("variant"), sep]
    rows = report["rows"]
    for r in rows:
        if r["fraction"] == 1.0:
            lines.append(_row(LABELS.get(r["variant"], r["variant"]), r))
    lines += ["", "## Data scaling (full model)", "", head.format("data"), sep]
    for r in rows:
        if r["variant"] == "full":
            lines.append(_row(f"{100 * r['fraction']:g}%", r))
    return "\n".join(lines) + "\n"


def _row(label: str, r: Mapping) -> str:
    paper = "-" if r["paper_mpjpe"] is None else f"{r['paper_mpjpe']:.2f}"
    steps = ", ".join("-" if x is None else str(x) for x in r["steps"])
    return (f"| {label} | " + " | ".join(_cell(r["metrics"].get(m)) for m in METRICS)
            + f" | {paper} | {steps} |")


def plot_scaling(report: Mapping, path: str | os.PathLike) -> None:
    """Error vs data fraction of the full model (MPJPE and the touch error), with intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted((r for r in report["rows"] if r["variant"] == "full"),
                  key=lambda r: r["fraction"])
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    for ax, name in zip(axes, ("mpjpe", "tactile_error")):
        xs = [100 * r["fraction"] for r in rows if name in r["metrics"]]
        ivs = [r["metrics"][name] for r in rows if name in r["metrics"]]
        ax.errorbar(xs, [iv["mean"] for iv in ivs], capsize=3, marker="o",
                    yerr=[[max(0.0, iv["mean"] - iv["low"]) for iv in ivs],
                          [max(0.0, iv["high"] - iv["mean"]) for iv in ivs]])
        ax.set_xscale("log")
        ax.set_xlabel("share of the training episodes (%)")
        ax.set_ylabel(name)
        ax.set_title(f"{name} on the test split (full model)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_ablation_report(report: Mapping, out_dir: str | os.PathLike) -> dict[str, Path]:
    """``ablation.json``, ``ablation.md`` and ``ablation.png`` in ``out_dir`` (atomically)."""
    from ttp_rl.suite.report import write_files

    return write_files(report, out_dir, stem="ablation", md=ablation_markdown, png=plot_scaling)
