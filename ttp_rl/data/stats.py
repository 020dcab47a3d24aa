"""Dataset statistics in the style of the paper's Figure "dataset statistics".

(a) the mean tactile value of every taxel, painted on the two MANO hands (palm side), over the
frames where the hand has a sensor (``observation.tactile.available``); (b) the counts of the
instruction prefixes (the first word of each episode's instruction, lower-cased), sorted by count.

(c) :func:`region_means`: per hand, the mean touch of each finger, of the fingertips and of the
palm (the mean over the region's taxels of (a)), which the command line prints as one JSON line.

Command line (headless, matplotlib's Agg backend)::

    python -m ttp_rl.data.stats DATASET_DIR --out stats.png

Examples:
    >>> stats = compute_dataset_stats("/path/to/dataset")  # doctest: +SKIP
    >>> stats.prefix_counts.most_common(1)  # doctest: +SKIP
    [('grasp', 57)]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.reader import open_dataset
from ttp_rl.keys import HAND_NAMES, NUM_HANDS, NUM_TAXELS

__all__ = [
    "DatasetStats",
    "instruction_prefix",
    "compute_dataset_stats",
    "region_means",
    "plot_dataset_stats",
    "main",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DatasetStats:
    """Summary statistics of a tactile dataset.

    Attributes:
        mean_tactile: float ``[hands, 351]`` mean reading per taxel over the frames where the
            hand is available (NaN for a hand that is never available).
        available_frames: int ``[hands]`` frames with data per hand.
        num_frames: total frames; num_episodes: total episodes.
        prefix_counts: instruction prefix -> number of episodes.
    """

    mean_tactile: np.ndarray
    available_frames: np.ndarray
    num_frames: int
    num_episodes: int
    prefix_counts: Counter


def instruction_prefix(instruction: str, *, words: int = 1) -> str:
    """The first ``words`` words of an instruction, lower-cased (``"Grasp the cup"`` -> ``"grasp"``)."""
    parts = instruction.strip().lower().split()
    if not parts:
        raise ValueError(f"empty instruction {instruction!r} has no prefix")
    return " ".join(parts[:words]).strip(".,;:!?")


def compute_dataset_stats(root: str | os.PathLike, *, prefix_words: int = 1) -> DatasetStats:
    """Read a LeRobot tactile dataset and compute :class:`DatasetStats`.

    Args:
        root: the dataset folder.

    Keyword Args:
        prefix_words: words per instruction prefix.
    """
    ds = open_dataset(root)
    names = [lf.TACTILE_BY_HAND[h] for h in HAND_NAMES] + [lf.TACTILE_AVAILABLE]
    missing = [n for n in names if n not in ds.features]
    if missing:
        raise ValueError(f"{root}: dataset has no tactile feature(s) {missing}")
    total = np.zeros((NUM_HANDS, NUM_TAXELS), dtype=np.float64)
    count = np.zeros(NUM_HANDS, dtype=np.int64)
    prefixes: Counter = Counter()
    for ep in range(ds.num_episodes):
        cols = ds.numpy_columns(ep, names)
        avail = cols[lf.TACTILE_AVAILABLE].astype(bool)  # [T, hands]
        for h, hand in enumerate(HAND_NAMES):
            values = cols[lf.TACTILE_BY_HAND[hand]]  # [T, 351]
            total[h] += values[avail[:, h]].sum(axis=0)
            count[h] += int(avail[:, h].sum())
        prefixes[instruction_prefix(ds.task(ep), words=prefix_words)] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count[:, None]  # [hands, 351]; NaN where count == 0
    return DatasetStats(mean, count, ds.num_frames, ds.num_episodes, prefixes)


#: the groups of :func:`region_means`: fingers (all their taxels), the fingertips, the palm
REGION_GROUPS = ("thumb", "index", "middle", "ring", "little", "fingertips", "palm")


def region_means(stats: DatasetStats) -> dict[str, dict[str, float] | None]:
    """hand -> group (:data:`REGION_GROUPS`) -> the mean touch over the group's taxels of
    ``stats.mean_tactile`` (``None`` for a hand without data). A finger is every taxel of its
    regions; ``fingertips`` the five ``*_tip`` regions; ``palm`` the ``palm_*`` regions."""
    from ttp_rl.spaces.taxels import load_taxel_layout

    out: dict[str, dict[str, float] | None] = {}
    for h, hand in enumerate(HAND_NAMES):
        if stats.available_frames[h] == 0:
            out[hand] = None
            continue
        layout = load_taxel_layout(side=hand)
        names = np.array(layout.region_names)[layout.taxel_region.numpy()]  # [351] region name
        groups = {g: np.char.startswith(names, g) for g in REGION_GROUPS[:5]}
        groups["fingertips"] = np.char.endswith(names, "_tip")
        groups["palm"] = np.char.startswith(names, "palm")
        out[hand] = {g: float(stats.mean_tactile[h, m].mean()) for g, m in groups.items()}
    return out


def _palm_view(vertices: np.ndarray, faces: np.ndarray, palm_normal: np.ndarray):
    """2-D palm-side projection: (xy ``[V, 2]``, indices of faces facing the viewer)."""
    n = palm_normal / np.linalg.norm(palm_normal)
    centred = vertices - vertices.mean(axis=0)
    # the in-plane axes: the main axis of the hand projected on the palm plane, and n x it
    _, _, vt = np.linalg.svd(centred - np.outer(centred @ n, n), full_matrices=False)
    u = vt[0]
    v = np.cross(n, u)
    xy = np.stack([centred @ u, centred @ v], axis=1)  # [V, 2]
    tri = vertices[faces]  # [F, 3, 3]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # [F, 3]
    visible = np.flatnonzero(fn @ n > 0)
    order = visible[np.argsort(tri[visible].mean(axis=1) @ n)]  # back to front
    return xy, order


def plot_dataset_stats(stats: DatasetStats, out: str | os.PathLike, *, title: str = "") -> Path:
    """Draw the two panels into one PNG (headless) and return its path.

    Args:
        stats: from :func:`compute_dataset_stats`.
        out: the PNG to write.

    Keyword Args:
        title: a figure title (e.g. the dataset name).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from ttp_rl.hand import make_hand_model
    from ttp_rl.spaces.tactile import taxels_to_vertices
    from ttp_rl.spaces.taxels import load_taxel_layout

    fig = plt.figure(figsize=(12, 4.5))
    grid = fig.add_gridspec(1, 3, width_ratios=[1, 1, 1.4])
    finite = stats.mean_tactile[np.isfinite(stats.mean_tactile)]
    vmax = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    mappable = None
    for h, hand in enumerate(HAND_NAMES):
        ax = fig.add_subplot(grid[0, h])
        model = make_hand_model(hand, flat_hand_mean=True)  # zero pose = the flat hand
        layout = load_taxel_layout(side=hand)
        with torch.no_grad():
            posed = model(betas=torch.zeros(1, 10), hand_pose=torch.zeros(1, 45))
        vertices = posed.vertices[0].double().numpy()  # [778, 3]
        faces = np.asarray(model.faces, dtype=np.int64)
        palm = _palm_normal(layout)
        xy, order = _palm_view(vertices, faces, palm)
        if stats.available_frames[h] == 0:
            vert_vals = np.full(len(vertices), np.nan)
            label = f"{hand} hand (no data)"
        else:
            vert_vals = taxels_to_vertices(
                torch.from_numpy(stats.mean_tactile[h]).float(), layout, fill=float("nan")
            ).double().numpy()  # [778]
            label = f"{hand} hand ({int(stats.available_frames[h])} frames)"
        corner = vert_vals[faces]  # [F, 3]; NaN on uncovered vertices
        count = np.isfinite(corner).sum(axis=1)
        face_vals = np.where(count > 0, np.nansum(corner, axis=1) / np.maximum(count, 1), np.nan)
        covered = np.isfinite(face_vals[order])
        if (~covered).any():  # faces without taxels (and hands without data): light grey
            ax.tripcolor(xy[:, 0], xy[:, 1], faces[order][~covered],
                         facecolors=np.full(int((~covered).sum()), 0.25), cmap="Greys", vmin=0.0,
                         vmax=1.0, edgecolors="none")  # fmt: skip
        if covered.any():
            mappable = ax.tripcolor(
                xy[:, 0], xy[:, 1], faces[order][covered], facecolors=face_vals[order][covered],
                cmap="YlOrRd", vmin=0.0, vmax=vmax, edgecolors="none",
            )  # fmt: skip
        if hand == "left":
            ax.invert_xaxis()
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.set_title(label)
    if mappable is not None:
        fig.colorbar(mappable, ax=fig.axes[:2], location="bottom", shrink=0.6, pad=0.02,
                     label="mean tactile (frames with data)")  # fmt: skip
    ax = fig.add_subplot(grid[0, 2])
    common = stats.prefix_counts.most_common()
    if common:
        words, counts = zip(*common)
        ax.barh(range(len(words)), counts, color="tab:blue")
        ax.set_yticks(range(len(words)), words)
        ax.invert_yaxis()
    ax.set_xlabel("episodes")
    ax.set_title("instruction prefixes")
    fig.suptitle(title or f"{stats.num_episodes} episodes, {stats.num_frames} frames")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def _palm_normal(layout) -> np.ndarray:
    """Mean rest normal of the layout's palm taxels (the viewing direction of the hand panels)."""
    names = [n.lower() for n in layout.region_names]
    palm = [i for i, n in enumerate(names) if "palm" in n]
    if not palm:
        raise ValueError(f"taxel layout {layout.version!r} has no palm region: {layout.region_names}")
    mask = np.isin(layout.taxel_region.numpy(), palm)
    return layout.rest_normal.numpy()[mask].mean(axis=0).astype(np.float64)


def main(argv: list[str] | None = None) -> int:
    """``python -m ttp_rl.data.stats DIR --out PNG``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", help="LeRobot tactile dataset folder")
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument("--prefix-words", type=int, default=1)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    stats = compute_dataset_stats(args.root, prefix_words=args.prefix_words)
    path = plot_dataset_stats(stats, args.out, title=Path(args.root).name)
    log.info("wrote %s (%d episodes, %d frames; prefixes %s)", path, stats.num_episodes,
             stats.num_frames, dict(stats.prefix_counts.most_common()))
    summary = {"episodes": stats.num_episodes, "frames": stats.num_frames,
               "available_frames": dict(zip(HAND_NAMES, map(int, stats.available_frames))),
               "mean_touch": region_means(stats),
               "prefixes": dict(stats.prefix_counts.most_common()), "figure": str(path)}
    sys.stdout.write(json.dumps(summary) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
