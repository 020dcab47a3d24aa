"""Streaming feature statistics for LeRobot's ``meta/stats.json`` (mean/std/min/max/q01/q99)."""

from __future__ import annotations

import numpy as np

__all__ = ["FeatureStats"]


class FeatureStats:
    """Streaming per-dim statistics of a feature, as LeRobot's stats.json holds them.

    mean/std/min/max are exact (float64 sums); q01/q99 come from a deterministic strided
    subsample of at most ``max_rows`` rows (every row while fewer; the stride doubles whenever the
    subsample would exceed it).

    >>> import numpy as np
    >>> s = FeatureStats(max_rows=1000)
    >>> s.update(np.arange(10.0).reshape(10, 1))
    >>> s.as_dict()["mean"], s.as_dict()["count"]
    ([4.5], [10])
    """

    def __init__(self, *, max_rows: int = 100_000) -> None:
        self.max_rows = max_rows
        self.count = 0
        self.sum = self.sumsq = self.min = self.max = None
        self.kept: list[np.ndarray] = []
        self.kept_rows = 0
        self.stride = 1

    def update(self, rows: np.ndarray) -> None:  # rows [n, *shape]
        x = rows.astype(np.float64)
        if self.sum is None:
            self.sum = x.sum(0)
            self.sumsq = (x * x).sum(0)
            self.min, self.max = x.min(0), x.max(0)
        else:
            self.sum += x.sum(0)
            self.sumsq += (x * x).sum(0)
            self.min, self.max = np.minimum(self.min, x.min(0)), np.maximum(self.max, x.max(0))
        phase = (-self.count) % self.stride
        sub = x[phase :: self.stride]
        self.kept.append(sub)
        self.kept_rows += len(sub)
        self.count += len(x)
        while self.kept_rows > self.max_rows:
            allrows = np.concatenate(self.kept)[::2]
            self.kept, self.kept_rows, self.stride = [allrows], len(allrows), self.stride * 2

    def as_dict(self) -> dict[str, list]:
        mean = self.sum / self.count
        var = np.maximum(self.sumsq / self.count - mean * mean, 0.0)
        kept = np.concatenate(self.kept)
        q01, q99 = np.quantile(kept, [0.01, 0.99], axis=0)
        return {
            "mean": mean.tolist(), "std": np.sqrt(var).tolist(), "min": self.min.tolist(),
            "max": self.max.tolist(), "q01": q01.tolist(), "q99": q99.tolist(),
            "count": [int(self.count)],
        }
