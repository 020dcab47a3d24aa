"""Headless PNG of the tactile heatmap on the two hands (matplotlib's Agg backend, no GPU/display).

The two rest hands of :meth:`~ttp_rl.viz.hands.TactileHands.rest` (palms up, side by side) are
drawn seen from above with an orthographic projection: every triangle is filled with the mean
of its vertices' heatmap colours (:meth:`TactileHands.colors`), shaded by a fixed light, and the
triangles are painted back to front. A colour bar shows the map; grey is "no sensor / no data".

>>> import torch
>>> render_tactile_png("/tmp/hands.png", torch.rand(2, 351))  # doctest: +SKIP
PosixPath('/tmp/hands.png')

Command line (a dataset frame; default: the frame of the episode with the most touch)::

    python -m ttp_rl.viz.export DATASET --episode 0 [--frame F] --out docs/tactile_heatmap.png
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

import numpy as np
import torch

from ttp_rl.keys import HAND_NAMES, NUM_HANDS, NUM_TAXELS
from ttp_rl.viz.hands import TactileHands

__all__ = ["render_tactile_png", "render_dataset_frame", "shaded_face_colors", "main"]

log = logging.getLogger(__name__)

_LIGHT = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])


def shaded_face_colors(
    vertices: np.ndarray, faces: np.ndarray, vertex_colors: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-face RGB in [0, 1] ``[F, 3]`` (mean vertex colour x Lambert shading) and face depth ``[F]``.

    Args:
        vertices: ``[V, 3]``; faces: int ``[F, 3]``; vertex_colors: uint8 ``[V, 3]``.
    """
    tri = vertices[faces]  # [F, 3, 3]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # [F, 3]
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True).clip(1e-12)
    shade = 0.45 + 0.55 * np.abs(normal @ _LIGHT)  # [F]; two-sided
    rgb = vertex_colors[faces].astype(np.float64).mean(1) / 255.0  # [F, 3]
    return (rgb * shade[:, None]).clip(0.0, 1.0), tri[:, :, 2].mean(1)


def render_tactile_png(
    path: str | os.PathLike,
    tactile: torch.Tensor | np.ndarray,
    *,
    available: torch.Tensor | np.ndarray | None = None,
    hands: TactileHands | None = None,
    title: str | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
    dpi: int = 150,
    size: tuple[float, float] = (8.0, 4.2),
) -> Path:
    """Render the touch of both hands to a PNG file.

    Args:
        path: the PNG to write (parent folders are created).
        tactile: float ``[hands, 351]`` (hands ordered left, right) in [0, 1] (or normalised with
            ``vmin`` / ``vmax``).

    Keyword Args:
        available: bool ``[hands]``; a hand without a sensor is drawn grey.
        hands: the hand meshes and colour map (default: a new :class:`TactileHands`).
        title: figure title.
        vmin / vmax: explicit normalisation of ``tactile`` (see
            :func:`ttp_rl.viz.heatmap.tactile_colors`).
        dpi / size: output resolution and figure size in inches.

    Returns:
        The written path.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    hands = hands if hands is not None else TactileHands()
    t = torch.as_tensor(np.asarray(tactile, dtype=np.float32) if not isinstance(tactile, torch.Tensor) else tactile)
    if t.shape != (NUM_HANDS, NUM_TAXELS):
        raise ValueError(f"tactile: expected [{NUM_HANDS}, {NUM_TAXELS}] (hands {HAND_NAMES}), got {list(t.shape)}")
    av = None if available is None else torch.as_tensor(np.asarray(available)).bool()
    colors = hands.colors(t, available=av, vmin=vmin, vmax=vmax)
    rest = {s: v.numpy().astype(np.float64) for s, v in hands.rest().items()}

    fig = Figure(figsize=size, dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.04, 0.84, 0.86))
    polys, fcols, depth = [], [], []
    for side in HAND_NAMES:
        rgb, z = shaded_face_colors(rest[side], hands.faces, colors[side])
        polys.append(rest[side][hands.faces][:, :, :2])  # [F, 3, 2], projected on xy
        fcols.append(rgb)
        depth.append(z)
        centre = rest[side][:, :2].mean(0)
        ax.text(centre[0], rest[side][:, 1].max() + 0.012, side, ha="center", va="bottom", fontsize=11)
    polys, fcols, depth = np.concatenate(polys), np.concatenate(fcols), np.concatenate(depth)
    order = np.argsort(depth)  # back (low z) to front
    ax.add_collection(PolyCollection(polys[order], facecolors=fcols[order], edgecolors=fcols[order], linewidths=0.2))
    allv = np.concatenate([rest[s] for s in HAND_NAMES])
    pad = 0.01
    ax.set_xlim(allv[:, 0].min() - pad, allv[:, 0].max() + pad)
    ax.set_ylim(allv[:, 1].min() - pad, allv[:, 1].max() + 0.03)
    ax.set_aspect("equal")
    ax.axis("off")
    cax = fig.add_axes((0.88, 0.12, 0.025, 0.7))
    lo, hi = (0.0, 1.0) if vmin is None else (vmin, vmax)
    fig.colorbar(ScalarMappable(norm=Normalize(lo, hi), cmap=hands.cmap), cax=cax, label="tactile")
    if title:
        fig.suptitle(title, fontsize=11)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def render_dataset_frame(
    path: str | os.PathLike,
    dataset: str | os.PathLike,
    episode: int,
    *,
    frame: int | None = None,
    **kwargs: object,
) -> tuple[Path, int]:
    """:func:`render_tactile_png` of one frame of a LeRobot tactile dataset.

    Args:
        path: the PNG to write.
        dataset: the dataset folder.
        episode: episode index.

    Keyword Args:
        frame: frame index (default: the frame with the largest total touch).
        **kwargs: :func:`render_tactile_png` options (default title: instruction and frame).

    Returns:
        (the written path, the frame rendered).
    """
    from ttp_rl.data import lerobot_format as lf  # same floor as viz: imported lazily
    from ttp_rl.data.reader import open_dataset

    ds = open_dataset(dataset)
    if not 0 <= episode < ds.num_episodes:
        raise IndexError(f"{str(ds.root)!r}: episode {episode!r} out of range [0, {ds.num_episodes})")
    names = [lf.TACTILE_BY_HAND[h] for h in HAND_NAMES] + [lf.TACTILE_AVAILABLE]
    cols = ds.numpy_columns(episode, names)
    tactile = np.stack([cols[lf.TACTILE_BY_HAND[h]] for h in HAND_NAMES], 1)  # [T, hands, 351]
    if frame is None:
        frame = int(tactile.reshape(len(tactile), -1).sum(-1).argmax())
    if not 0 <= frame < len(tactile):
        raise IndexError(f"{str(ds.root)!r}: episode {episode}: frame {frame!r} out of range [0, {len(tactile)})")
    kwargs.setdefault("title", f"{ds.task(episode)!r} (episode {episode}, frame {frame})")
    out = render_tactile_png(path, tactile[frame], available=cols[lf.TACTILE_AVAILABLE][frame], **kwargs)
    return out, frame


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="PNG of a dataset frame's touch on the two hands.")
    parser.add_argument("dataset")
    parser.add_argument("--episode", type=int, default=0)
    parser.add_argument("--frame", type=int, default=None, help="default: the frame with the most touch")
    parser.add_argument("--out", required=True)
    parser.add_argument("--dpi", type=int, default=150)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    path, frame = render_dataset_frame(args.out, args.dataset, args.episode, frame=args.frame, dpi=args.dpi)
    log.info("wrote %s (episode %d, frame %d)", path, args.episode, frame)
    return 0


if __name__ == "__main__":
    sys.exit(main())
