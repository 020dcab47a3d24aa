"""A task's scripted-expert demos as a cached LeRobot dataset, and its expert's cached report.

:func:`ensure_demos` collects a task's expert demos once (:func:`ttp_rl.envs.demos.
collect_episodes`) and writes them with :class:`ttp_rl.data.writer.LeRobotWriter`; later calls
with the same arguments reuse the folder. :func:`expert_report` evaluates the expert on a task's
splits (:func:`ttp_rl.envs.evaluate.evaluate_policy`), cached as JSON. A cache entry is named by
the task, the seed, the count and a hash of every keyword argument that shapes it (and the
task's :attr:`~ttp_rl.envs.task_spec.TaskSpec.revision`), and is
written to a temporary sibling and renamed into place: a killed run leaves no half-written cache.
The root is ``cache_dir``, else ``$TTP_RL_CACHE/demos``, else ``~/.cache/ttp_rl/demos``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Mapping
from pathlib import Path

from ttp_rl import keys

__all__ = ["cache_root", "episode_frames", "ensure_demos", "expert_report"]

logger = logging.getLogger(__name__)


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """Where cached demos and expert reports live."""
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    base = os.environ.get("TTP_RL_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "ttp_rl") / "demos"


def _key(**parts) -> str:
    """A short stable hash of JSON-able ``parts``."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def episode_frames(ep, cameras: tuple[str, ...]) -> dict:
    """One collected episode ``[T]`` -> the writer's feature name -> ``[T, ...]`` numpy arrays
    (``cameras``: the names of the image stack's views, in order)."""
    from ttp_rl.data import lerobot_format as lf

    tactile = ep.get(keys.TACTILE_KEY).numpy()  # [T, hands, 351]
    mask = ep.get(keys.STATE_MASK_KEY).numpy()  # [T, 200]
    frames = {lf.STATE: ep.get(keys.STATE_KEY).numpy(), lf.STATE_MASK: mask,
              lf.ACTION: ep.get(keys.ACTION_KEY).numpy(), lf.ACTION_MASK: mask,
              lf.TACTILE_AVAILABLE: ep.get(keys.TACTILE_AVAILABLE_KEY).numpy()}
    for i, hand in enumerate(keys.HAND_NAMES):
        frames[lf.TACTILE_BY_HAND[hand]] = tactile[:, i]
    images = ep.get(keys.IMAGE_KEY)  # [T, V, 3, H, W]
    for v, camera in enumerate(cameras):
        img = images[:, v].permute(0, 2, 3, 1).contiguous()  # [T, H, W, 3]
        frames[lf.image_feature(camera)] = img.numpy()
    return frames


def ensure_demos(task: str, *, episodes: int, seed: int, env_kwargs: Mapping,
                 expert_kwargs: Mapping | None = None,
                 cache_dir: str | os.PathLike | None = None) -> tuple[Path, bool]:
    """The task's expert demos (successful episodes) as a LeRobot dataset; ``(root, reused)``.

    Args:
        task: a task name or env id (its in-distribution split is collected).

    Keyword Args:
        episodes: successful episodes to keep.
        seed: the env's and the expert's seed.
        env_kwargs: keyword arguments of :func:`ttp_rl.envs.transforms.make_tactile_env`
            (``obs_mode="rgb"``: the dataset stores the camera images).
        expert_kwargs: keyword arguments of the task's scripted expert.
        cache_dir: the cache's root (:func:`cache_root`).
    """
    from ttp_rl.data import lerobot_format as lf
    from ttp_rl.data.staging import staging_dir
    from ttp_rl.data.writer import LeRobotWriter
    from ttp_rl.envs.demos import collect_episodes
    from ttp_rl.envs.tasks import get_task

    spec = get_task(task)
    expert_kwargs = dict(expert_kwargs or {})
    tag = _key(env=dict(env_kwargs), expert=expert_kwargs, revision=spec.revision)
    name = f"{spec.env_id}-seed{seed}-n{episodes}-{tag}"
    root = cache_root(cache_dir) / name
    if (root / lf.INFO_PATH).exists():
        return root, True
    t0 = time.perf_counter()
    eps = collect_episodes(
        lambda: spec.make_expert(seed=seed, embodiment=spec.embodiment, **expert_kwargs),
        env_id=spec.env_id, episodes=episodes, seed=seed, env_kwargs=env_kwargs)
    if not eps:
        raise RuntimeError(f"{spec.env_id}: the expert succeeded in no episode (seed {seed!r}, "
                           f"env {dict(env_kwargs)!r}); no demos to train on")
    tmp = staging_dir(root)  # renamed into place once complete
    cameras = {}
    if keys.IMAGE_KEY in eps[0].keys(True):
        size = tuple(eps[0].get(keys.IMAGE_KEY).shape[-2:])
        cameras = {camera: size for camera in spec.cameras}
    writer = LeRobotWriter(tmp, fps=spec.control_freq,
                           features=lf.tactile_features(cameras=cameras),
                           embodiment=spec.embodiment)
    for ep in eps:
        instruction = ep.get_non_tensor(keys.INSTRUCTION_KEY)
        if isinstance(instruction, list):
            instruction = instruction[0]
        writer.add_episode(episode_frames(ep, tuple(cameras)), task=str(instruction))
    writer.finalize()
    try:
        os.replace(tmp, root)
    except OSError:  # another process (a parallel run, a torchrun rank) finished it first
        if not (root / lf.INFO_PATH).exists():
            raise
        shutil.rmtree(tmp, ignore_errors=True)
        return root, True
    logger.info("collected %d demos into %s in %.0f s", len(eps), root, time.perf_counter() - t0)
    return root, False


def expert_report(task: str, *, episodes: int, seed: int, env_kwargs: Mapping,
                  expert_kwargs: Mapping | None = None,
                  cache_dir: str | os.PathLike | None = None) -> dict:
    """The task's scripted expert evaluated on its splits (cached as JSON): the report of
    :func:`ttp_rl.envs.evaluate.evaluate_policy` on the same seeded episodes a policy gets."""
    from ttp_rl.envs.evaluate import evaluate_policy
    from ttp_rl.envs.tasks import get_task

    spec = get_task(task)
    expert_kwargs = dict(expert_kwargs or {})
    reconfigure = True  # every episode depends on its seed alone (evaluate_policy's default)
    tag = _key(env=dict(env_kwargs), expert=expert_kwargs, splits=spec.splits,
               revision=spec.revision, reconfigure=reconfigure)
    path = cache_root(cache_dir) / f"expert-{spec.name}-seed{seed}-n{episodes}-{tag}.json"
    if path.exists():
        return json.loads(path.read_text())
    report = evaluate_policy(
        lambda: spec.make_expert(seed=seed, embodiment=spec.embodiment, **expert_kwargs),
        splits=spec.splits, episodes=episodes, seed=seed, metrics=spec.metrics,
        env_kwargs=env_kwargs, reconfigure=reconfigure)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp-{os.getpid()}")
    tmp.write_text(json.dumps(report, indent=2))
    os.replace(tmp, path)
    return report
