"""Paired comparison of two policies evaluated on the same seeded episodes.

:func:`ttp_rl.envs.evaluate.evaluate_policy` seeds each split's env once, and every episode's
seed comes from that env's generator, one per reset: two evaluations with the same ``seed``,
split and episode count run the same episodes in the same order, whatever the policies do. So
their per-episode outcomes pair by position, and McNemar's exact test on the discordant pairs
says whether the two success rates differ::

    python -m ttp_rl.envs.compare runs/ttp/eval_policy.json runs/blind/eval_policy.json

prints, as its last line, one JSON object: per split both success counts, the discordant pairs
(``a_only``: episodes only policy A solved, ``b_only``), the difference in success rate and
McNemar's exact two-sided p-value; and for every numeric metric both reports carry per episode
(e.g. Peeling's ``peeled_cm``), the paired difference A - B: its mean over the episodes with
the 95% Student-t interval of the per-episode differences (``metrics``).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["mcnemar_exact", "compare_reports", "compare_episodes", "numeric_entries", "main"]


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """McNemar's exact two-sided p-value from the discordant pair counts (a binomial test of
    ``a_only`` successes in ``a_only + b_only`` trials at 1/2)."""
    if a_only < 0 or b_only < 0:
        raise ValueError(f"discordant counts must be >= 0, got {a_only!r}, {b_only!r}")
    n = a_only + b_only
    if n == 0:
        return 1.0
    k = min(a_only, b_only)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def compare_reports(a: dict, b: dict) -> dict:
    """Pair two :func:`~ttp_rl.envs.evaluate.evaluate_policy` reports (with ``per_episode``).

    Raises ``ValueError`` naming what differs when they did not run the same episodes (seed,
    episode count, a split's env id) or a report has no per-episode outcomes.
    """
    for name in ("seed", "episodes"):
        if a.get(name) != b.get(name):
            raise ValueError(f"the reports ran different episodes: {name} {a.get(name)!r} vs "
                             f"{b.get(name)!r}")
    out = {"policies": [a.get("policy"), b.get("policy")], "seed": a.get("seed"),
           "episodes": a.get("episodes"), "splits": {}}
    for split in sorted(set(a["splits"]) & set(b["splits"])):
        sa, sb = a["splits"][split], b["splits"][split]
        if sa["env_id"] != sb["env_id"]:
            raise ValueError(f"split {split!r}: env ids {sa['env_id']!r} vs {sb['env_id']!r}")
        if "per_episode" not in sa or "per_episode" not in sb:
            raise ValueError(f"split {split!r}: a report has no 'per_episode' outcomes (write "
                             f"the full report: evaluate --out, or posttrain's eval_policy.json)")
        out["splits"][split] = {"env_id": sa["env_id"],
                                **compare_episodes(sa["per_episode"], sb["per_episode"],
                                                   where=f"split {split!r}")}
    return out


def compare_episodes(rows_a: Sequence[dict], rows_b: Sequence[dict], *, where: str) -> dict:
    """Two policies' per-episode rows of the same episodes, in order: both success counts, the
    discordant pairs, the difference in success rate, McNemar's exact p-value and the paired
    ``metrics`` (``ValueError`` starting with ``where`` when the rows are not the same episodes)."""
    if len(rows_a) != len(rows_b):
        raise ValueError(f"{where}: {len(rows_a)} vs {len(rows_b)} episodes")
    for i, (ea, eb) in enumerate(zip(rows_a, rows_b)):
        if "seed" in ea and "seed" in eb and ea["seed"] != eb["seed"]:
            raise ValueError(f"{where}, episode {i}: seeds {ea['seed']!r} vs {eb['seed']!r} "
                             f"(not the same episodes)")
    ra = [bool(r["success"]) for r in rows_a]
    rb = [bool(r["success"]) for r in rows_b]
    a_only = sum(x and not y for x, y in zip(ra, rb))
    b_only = sum(y and not x for x, y in zip(ra, rb))
    return {"n": len(ra), "a_successes": sum(ra), "b_successes": sum(rb), "a_only": a_only,
            "b_only": b_only, "difference": (sum(ra) - sum(rb)) / len(ra),
            "mcnemar_p": mcnemar_exact(a_only, b_only),
            "metrics": _paired_metrics(rows_a, rows_b)}


#: per-episode entries that are bookkeeping, not a task's metric
_NOT_METRICS = frozenset({"traj_id", "seed", "steps", "success", "physics_unstable",
                          "action_clip_count"})


def numeric_entries(rows: Sequence[dict], *, exclude=frozenset()) -> list[str]:
    """The entries every row has with a number (not a bool) in every row, sorted, less
    ``exclude``: the metrics a set of per-episode rows can be summarised or paired on."""
    if not rows:
        return []
    names = set.intersection(*(set(r) for r in rows)) - set(exclude)
    return sorted(n for n in names if all(
        isinstance(r[n], (int, float)) and not isinstance(r[n], bool) for r in rows))


def _paired_metrics(rows_a: Sequence[dict], rows_b: Sequence[dict]) -> dict:
    """``{name: {"a_mean", "b_mean", "difference": {mean, low, high, n}}}`` for every numeric
    metric every episode of both reports has (the difference: A - B per episode, its mean and
    95% Student-t interval)."""
    from ttp_rl.envs.evaluate import mean_interval

    out = {}
    for name in numeric_entries([*rows_a, *rows_b], exclude=_NOT_METRICS):
        a = [r[name] for r in rows_a]
        b = [r[name] for r in rows_b]
        out[name] = {"a_mean": sum(a) / len(a), "b_mean": sum(b) / len(b),
                     "difference": mean_interval([x - y for x, y in zip(a, b)])}
    return out


def main(argv: Sequence[str] | None = None) -> dict:
    """``python -m ttp_rl.envs.compare REPORT_A REPORT_B``: the last line is one JSON object."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m ttp_rl.envs.compare",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="policy A's full evaluation report (JSON)")
    parser.add_argument("b", type=Path, help="policy B's, on the same seed and episodes")
    args = parser.parse_args(argv)
    reports = []
    for path in (args.a, args.b):
        try:
            reports.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as err:
            parser.error(f"{path}: {err}")
    try:
        result = compare_reports(*reports)
    except (ValueError, KeyError) as err:
        parser.error(f"{args.a} vs {args.b}: {err}")
    sys.stdout.write(json.dumps(result) + "\n")
    return result


if __name__ == "__main__":
    main()
