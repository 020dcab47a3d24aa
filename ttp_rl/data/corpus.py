"""The default pre-training corpus: the embedded human part and a simulated robot part, mixed.

The paper pre-trains on human data (HOI-Tac, DeskTask-Tac) mixed with simulated robot episodes
whose contact patches are projected onto MANO (InternData-Tac). ttp_rl's embedded stand-ins:

- ``human``: the synthetic H-Tac-like episodes of :mod:`ttp_rl.data.synthetic` (both hands,
  ``human_mano``; 10 fps);
- ``sim``: scripted ManiSkill robot episodes of :mod:`ttp_rl.data.sim_corpus` (pick, stack,
  push with the panda gripper, a wrap-and-tilt with the Inspire hand; none an evaluated task),
  recorded at the same 10 Hz, their contact-patch sidecars converted onto MANO.

:func:`generate_corpus` writes both into ONE LeRobot dataset (per-episode embodiments; the
robot episodes carry zeros in the MANO features, which their state masks exclude and the
pre-training metrics, computed on ``human_mano`` samples only, never read), the sim part's
sidecars under ``sidecars/episode_<dataset index>.parquet``. A mix is ``{"human": N, "sim":
M}`` episode counts: the parts' weights are their episodes' share of the samples.
:func:`ensure_corpus` generates a mix once into the cache, named by it.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["PARTS", "DEFAULT_MIX", "CORPUS_FPS", "corpus_name", "generate_corpus",
           "ensure_corpus"]

log = logging.getLogger(__name__)

PARTS = ("human", "sim")
#: the main job's default: the 200 human episodes of the embedded dataset and 24 robot episodes
DEFAULT_MIX: dict[str, int] = {"human": 200, "sim": 24}
CORPUS_FPS = 10
_CAMERA = "ego"


def _checked(mix: Mapping[str, int]) -> dict[str, int]:
    unknown = sorted(set(mix) - set(PARTS))
    if unknown:
        raise KeyError(f"data.mix parts {unknown} are unknown; expected some of {list(PARTS)}")
    out = {p: int(mix.get(p, 0)) for p in PARTS}
    if any(v < 0 for v in out.values()) or sum(out.values()) == 0:
        raise ValueError(f"data.mix={dict(mix)}: episode counts must be >= 0 and not all 0")
    return out


def corpus_name(mix: Mapping[str, int], *, seed: int = 0) -> str:
    """The cache folder of a mix: the human part's version, the counts, the sim part's
    :data:`~ttp_rl.data.sim_corpus.SIM_VERSION` and the seed (a mix of the human part alone at
    its default size is the embedded default dataset itself)."""
    from ttp_rl.data.sim_corpus import SIM_VERSION
    from ttp_rl.data.synthetic import DEFAULT_EPISODES, DEFAULT_SEED, DEFAULT_VERSION

    m = _checked(mix)
    if m["sim"] == 0 and m["human"] == DEFAULT_EPISODES and seed == DEFAULT_SEED:
        return DEFAULT_VERSION
    return f"corpus-{DEFAULT_VERSION}-h{m['human']}-sim{SIM_VERSION}-s{m['sim']}-seed{seed}"


def generate_corpus(out: str | os.PathLike, *, mix: Mapping[str, int], seed: int = 0,
                    image_size: int = 64, workers: int | None = None,
                    overwrite: bool = False) -> Path:
    """Write the mix's episodes (human first, then sim; deterministic for ``seed``) into the
    LeRobot dataset folder ``out`` and return it; ``workers``: the human part's generator
    processes (default ``min(2, cpu count)``)."""
    from ttp_rl.data import lerobot_format as lf
    from ttp_rl.data.interndata_tac import write_sidecar
    from ttp_rl.data.sim_corpus import sidecar_path, sim_episodes
    from ttp_rl.data.synthetic import EMBODIMENT, synthetic_episodes
    from ttp_rl.data.writer import LeRobotWriter
    from ttp_rl.progress import Progress

    m = _checked(mix)
    t0 = time.perf_counter()
    sides = ("right", "left")
    features = lf.tactile_features(cameras={_CAMERA: (image_size, image_size)}, mano_sides=sides)
    writer = LeRobotWriter(out, fps=CORPUS_FPS, features=features, embodiment=EMBODIMENT,
                           overwrite=overwrite)
    workers = max(1, min(int(workers or min(2, os.cpu_count() or 1)), max(m["human"], 1)))
    with Progress(f"generating the corpus ({m['human']} human + {m['sim']} sim episodes)",
                  total=m["human"] + m["sim"], unit="episode") as bar:
        if m["human"]:
            for frames, task in synthetic_episodes(episodes=m["human"], seed=seed,
                                                   image_size=image_size, workers=workers):
                writer.add_episode(frames, task=task)
                bar.update(1)
        if m["sim"]:
            for ep in sim_episodes(episodes=m["sim"], seed=seed, image_size=image_size,
                                   control_freq=CORPUS_FPS):
                t = len(ep.frames[lf.STATE])
                mano = {lf.mano_feature(side, field): np.zeros(
                    (t, *features[lf.mano_feature(side, field)]["shape"]), np.float32)
                    for side in sides for field in lf.MANO_FIELDS}  # fmt: skip
                index = writer.add_episode({**ep.frames, **mano}, task=ep.task,
                                           embodiment=ep.embodiment)
                write_sidecar(sidecar_path(out, index), ep.patches)
                bar.update(1)
        path = writer.finalize()
    log.info("corpus: wrote %s to %s in %.1f s", m, path, time.perf_counter() - t0)
    return path


def ensure_corpus(mix: Mapping[str, int] | None = None, *, seed: int = 0,
                  cache_dir: str | os.PathLike | None = None) -> Path:
    """The mix's corpus folder in the cache (``cache_dir`` default
    :func:`ttp_rl.data.synthetic.default_cache_dir`), generated on first use into a temporary
    sibling renamed into place (a crash leaves no half corpus under the final name)."""
    from ttp_rl.data import lerobot_format as lf
    from ttp_rl.data.staging import publish, staging_dir
    from ttp_rl.data.synthetic import DEFAULT_VERSION, default_cache_dir, ensure_default_dataset

    mix = DEFAULT_MIX if mix is None else mix
    name = corpus_name(mix, seed=seed)
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    final = root / name
    if name == DEFAULT_VERSION:  # the embedded default dataset alone
        return ensure_default_dataset(root)
    if (final / lf.INFO_PATH).exists():
        return final
    if final.exists():
        raise FileExistsError(f"{final} exists but holds no {lf.INFO_PATH}: not a complete "
                              "corpus; delete it to let ensure_corpus regenerate it")
    root.mkdir(parents=True, exist_ok=True)
    tmp = staging_dir(final)
    log.info("generating the pre-training corpus %s into %s (first use)", dict(mix), final)
    generate_corpus(tmp, mix=mix, seed=seed)
    return publish(tmp, final, marker=lf.INFO_PATH)  # another writer's copy wins a race
