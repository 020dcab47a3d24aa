"""The embedded default dataset: a synthetic H-Tac-like human hand-object dataset.

What the pre-training recipe trains on when it is given no dataset. Each episode: the right
hand, the left hand or both (the paper's H-Tac has both hands, the right stronger) grasp, lift,
place, move, push, stack, insert, pour, wipe, squeeze, pinch, peel, fold or hold one primitive
object (box, ball, cylinder or capsule; two size classes; eight colours; ``stack`` / ``insert``
add a target object) on a textured table, following a language instruction led by the verb
(:mod:`ttp_rl.data.synthetic_tasks`; grasps with an opposed thumb and palm contact,
:mod:`ttp_rl.data.synthetic_grasps`; motions, :mod:`ttp_rl.data.synthetic_scripts`). Per frame
it stores:

- ``observation.images.ego``: a 64x64 egocentric RGB frame rendered by MuJoCo (offscreen, EGL)
  from the posed 778-vertex hand meshes, the objects and the table
  (:mod:`ttp_rl.data.synthetic_scene`);
- ``observation.state`` / ``action``: the ``human_mano`` embodiment's unified 200-dim vectors.
  State ``s_t`` is the hands' MANO parameters at frame ``t``; the action ``a_t`` is the state of
  frame ``t + 1`` (absolute next pose; the last frame repeats itself), the usual convention for
  human data without a controller;
- ``observation.mano.{right,left}.*``: the MANO parameters themselves;
- ``observation.tactile.{right,left}``: the HOI-Tac pipeline's output (:mod:`ttp_rl.data.hoi_tac`:
  per-vertex contact = analytic signed distance to any object below 5 mm, pooled per taxel);
- a hand ABSENT from an episode has its state/action dims masked out (``state_mask`` /
  ``action_mask`` False), zeros in its MANO and tactile features and
  ``observation.tactile.available`` False ("no data", never "no contact", as the paper does for
  inactive arms).

Generation is deterministic for a seed (episode ``i`` draws from ``numpy.random.default_rng([seed,
i])``). Command line::

    python -m ttp_rl.data.synthetic --out DIR --episodes N --seed S

:func:`ensure_default_dataset` generates the default dataset once into a cache and reuses it.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.hoi_tac import DEFAULT_CONTACT_THRESHOLD, vertex_contacts
from ttp_rl.data.staging import publish, staging_dir
from ttp_rl.data.synthetic_tasks import COLOURS, EpisodeSpec, instruction, sample_episode_spec
from ttp_rl.keys import ACTION_DIM, HAND_NAMES, NUM_HANDS, NUM_TAXELS
from ttp_rl.progress import Progress
from ttp_rl.spaces.tactile import vertices_to_taxels

__all__ = [
    "EMBODIMENT",
    "DEFAULT_VERSION",
    "DEFAULT_EPISODES",
    "DEFAULT_SEED",
    "DEFAULT_FPS",
    "DEFAULT_IMAGE_SIZE",
    "SyntheticEpisode",
    "SyntheticGenerator",
    "synthetic_episodes",
    "generate_dataset",
    "default_cache_dir",
    "ensure_default_dataset",
    "main",
]

log = logging.getLogger(__name__)

#: The embodiment every synthetic episode is recorded as.
EMBODIMENT: str = "human_mano"
#: Name (and version) of the default dataset's cache folder; bump when the generator changes.
DEFAULT_VERSION: str = "default-v2"  # v2: both hands, thumb opposition, palm contact, 15 verbs
DEFAULT_EPISODES: int = 200
DEFAULT_SEED: int = 0
DEFAULT_FPS: float = 10.0
DEFAULT_IMAGE_SIZE: int = 64
_CAMERA = "ego"
_SIDES = ("right", "left")


@dataclass(frozen=True)
class SyntheticEpisode:
    """One generated episode: the writer's ``frames`` dict plus what produced it.

    Attributes:
        frames: feature name -> array ``[T, *shape]`` (exactly the dataset's features).
        task: the instruction; spec: the sampled :class:`EpisodeSpec`.
        keypoints: side -> float ``[T, 21, 3]``, the keypoints (world, m) of the episode's hands.
    """

    frames: dict[str, np.ndarray]
    task: str
    spec: EpisodeSpec
    keypoints: dict[str, np.ndarray]


def _features(image_size: int) -> dict[str, dict]:
    return lf.tactile_features(cameras={_CAMERA: (image_size, image_size)}, mano_sides=_SIDES)


class SyntheticGenerator:
    """Generates synthetic episodes (owns the hand model, taxel layout and MuJoCo renderer).

    Keyword Args:
        seed: dataset seed.
        image_size: square image side (pixels).
        contact_threshold: HOI-Tac contact distance (m).

    Examples:
        >>> with SyntheticGenerator(seed=0) as gen:  # doctest: +SKIP
        ...     ep = gen.episode(0)
        >>> ep.frames["observation.state"].shape  # doctest: +SKIP
        (49, 200)
    """

    def __init__(
        self,
        *,
        seed: int = DEFAULT_SEED,
        image_size: int = DEFAULT_IMAGE_SIZE,
        contact_threshold: float = DEFAULT_CONTACT_THRESHOLD,
    ) -> None:
        from ttp_rl.data.synthetic_motion import HandRig
        from ttp_rl.data.synthetic_scene import SyntheticScene
        from ttp_rl.hand import make_hand_model
        from ttp_rl.spaces.embodiments import get_embodiment
        from ttp_rl.spaces.taxels import load_taxel_layout

        self.seed = int(seed)
        self.image_size = int(image_size)
        self.threshold = float(contact_threshold)
        self.models = {side: make_hand_model(side) for side in _SIDES}
        self.rigs = {side: HandRig(model) for side, model in self.models.items()}
        self.layouts = {side: load_taxel_layout(side=side) for side in _SIDES}
        self.embodiment = get_embodiment(EMBODIMENT)
        self.features = _features(self.image_size)
        self.scene = SyntheticScene(
            {side: (rig.faces, rig.rest_vertices) for side, rig in self.rigs.items()},
            width=self.image_size, height=self.image_size,
        )
        emb = self.embodiment
        self.state_mask, self.action_mask = {}, {}
        for side in _SIDES:  # each hand's unified dims
            native = torch.zeros(emb.native_dim)
            for field in ("transl", "global_orient", "beta", "theta"):
                native[emb.field_slice(f"{side}_{field}")] = 1.0
            used = emb.to_unified(native) != 0  # [200]
            self.state_mask[side] = (emb.state_mask() & used).numpy()
            self.action_mask[side] = (emb.action_mask() & used).numpy()

    def spec(self, index: int) -> EpisodeSpec:
        """The spec of episode ``index`` (deterministic in ``(seed, index)``)."""
        return sample_episode_spec(np.random.default_rng([self.seed, int(index)]))

    def episode(self, index: int) -> SyntheticEpisode:
        """Generate episode ``index`` (bitwise identical in any process: torch runs on one
        thread here, so reductions never split differently)."""
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return self._episode(index)
        finally:
            torch.set_num_threads(threads)

    def _episode(self, index: int) -> SyntheticEpisode:
        from ttp_rl.data.synthetic_scripts import script_episode

        spec = self.spec(index)
        motion = script_episode(spec, self.rigs)
        t = motion.num_frames
        shapes, poses = [spec.shape], [motion.object_pose]
        shown = [(spec.shape, COLOURS[spec.colour])]
        if spec.target is not None:
            shapes.append(spec.target)
            poses.append(motion.target_pose)
            shown.append((spec.target, COLOURS[spec.target_colour]))
        obj_pose = torch.as_tensor(np.stack(poses, axis=1), dtype=torch.float32)  # [T, n, 4, 4]
        tactile = torch.zeros(t, NUM_HANDS, NUM_TAXELS)
        available = torch.zeros(t, NUM_HANDS, dtype=torch.bool)
        emb = self.embodiment
        native = torch.zeros(t, emb.native_dim)
        state_mask = np.zeros(ACTION_DIM, bool)  # [200]: the union of the episode's hands' dims
        action_mask = np.zeros_like(state_mask)
        frames: dict[str, np.ndarray] = {}
        for side in _SIDES:
            h = HAND_NAMES.index(side)
            hand = motion.hands.get(side)
            for field in lf.MANO_FIELDS:  # zeros for an absent hand (masked, unavailable)
                size = self.features[lf.mano_feature(side, field)]["shape"]
                frames[lf.mano_feature(side, field)] = (
                    hand.mano[field].numpy().astype(np.float32) if hand is not None
                    else np.zeros((t, *size), np.float32))
            if hand is None:
                continue
            # HOI-Tac on the already posed mesh: binary contacts by distance threshold -> taxels
            contact = vertex_contacts(hand.vertices, shapes, obj_pose, threshold=self.threshold)
            tactile[:, h] = vertices_to_taxels(contact.float(), self.layouts[side],
                                               validate=False)
            available[:, h] = True
            for field, mano_name in (("transl", "transl"), ("global_orient", "global_orient"),
                                     ("beta", "betas"), ("theta", "hand_pose")):  # fmt: skip
                native[:, emb.field_slice(f"{side}_{field}")] = hand.mano[mano_name]
            state_mask |= self.state_mask[side]
            action_mask |= self.action_mask[side]
        state = emb.to_unified(native).numpy().astype(np.float32)  # [T, 200]
        action = np.concatenate([state[1:], state[-1:]], axis=0)  # a_t = s_{t+1}
        action = np.where(action_mask, action, 0.0).astype(np.float32)
        self.scene.set_objects(shown)
        self.scene.set_table_rgba(spec.table_rgba)
        verts = {side: hand.vertices.double().numpy() for side, hand in motion.hands.items()}
        images = np.stack([
            self.scene.render({side: v[i] for side, v in verts.items()}, [p[i] for p in poses])
            for i in range(t)])  # fmt: skip
        frames.update({
            lf.image_feature(_CAMERA): images,
            lf.STATE: state,
            lf.STATE_MASK: np.tile(state_mask, (t, 1)),
            lf.ACTION: action,
            lf.ACTION_MASK: np.tile(action_mask, (t, 1)),
            lf.TACTILE_AVAILABLE: available.numpy(),
        })
        for h, name in enumerate(HAND_NAMES):
            frames[lf.TACTILE_BY_HAND[name]] = tactile[:, h].numpy().astype(np.float32)
        keypoints = {side: hand.keypoints.numpy() for side, hand in motion.hands.items()}
        return SyntheticEpisode(frames, instruction(spec), spec, keypoints)

    def close(self) -> None:
        self.scene.close()

    def __enter__(self) -> SyntheticGenerator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_WORKER_GENERATOR: SyntheticGenerator | None = None


def _worker_init(seed: int, image_size: int) -> None:
    global _WORKER_GENERATOR
    torch.set_num_threads(1)
    _WORKER_GENERATOR = SyntheticGenerator(seed=seed, image_size=image_size)


def _worker_episode(index: int) -> tuple[dict[str, np.ndarray], str]:
    assert _WORKER_GENERATOR is not None
    ep = _WORKER_GENERATOR.episode(index)
    return ep.frames, ep.task


def synthetic_episodes(*, episodes: int, seed: int, image_size: int, workers: int):
    """Yield ``(frames, task)`` of episodes ``0..episodes-1`` in order (``workers`` > 1:
    generated in that many spawned processes)."""
    if workers <= 1:
        with SyntheticGenerator(seed=seed, image_size=image_size) as gen:
            for i in range(episodes):
                ep = gen.episode(i)
                yield ep.frames, ep.task
        return
    import multiprocessing

    # spawn: each worker builds its own EGL context and torch state (fork is unsafe for both)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers, initializer=_worker_init, initargs=(seed, image_size)) as pool:
        yield from pool.imap(_worker_episode, range(episodes), chunksize=2)


def generate_dataset(
    out: str | os.PathLike,
    *,
    episodes: int = DEFAULT_EPISODES,
    seed: int = DEFAULT_SEED,
    image_size: int = DEFAULT_IMAGE_SIZE,
    fps: float = DEFAULT_FPS,
    workers: int | None = None,
    overwrite: bool = False,
) -> Path:
    """Generate a synthetic dataset into ``out`` (a LeRobot v3.0 folder) and return its path.

    Keyword Args:
        episodes: number of episodes (> 0).
        seed: dataset seed; the same seed gives identical arrays (whatever ``workers``).
        image_size: square ego-camera image side.
        fps: frame rate recorded in the dataset (the scripts are timed in frames; 10 fps makes
            the motion human-speed).
        workers: generator processes (default: ``min(2, cpu count)``; 1 generates in this
            process). Episodes are written in index order either way.
        overwrite: replace an existing non-empty ``out``.
    """
    from ttp_rl.data.writer import LeRobotWriter

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    workers = max(1, min(int(workers), episodes))
    start = time.perf_counter()
    writer = LeRobotWriter(out, fps=fps, features=_features(image_size), embodiment=EMBODIMENT,
                           overwrite=overwrite)  # fmt: skip
    stream = synthetic_episodes(episodes=episodes, seed=seed, image_size=image_size,
                                workers=workers)
    with Progress(f"generating {episodes} synthetic episodes", total=episodes,
                  unit="episode") as bar:
        for frames, task in stream:
            writer.add_episode(frames, task=task)
            bar.update(1)
        path = writer.finalize()
    log.info("synthetic: wrote %d episodes to %s in %.1f s (%d worker(s))", episodes, path,
             time.perf_counter() - start, workers)  # fmt: skip
    return path


def default_cache_dir() -> Path:
    """``$TTP_RL_CACHE/datasets`` if ``TTP_RL_CACHE`` is set, else ``~/.cache/ttp_rl/datasets``."""
    base = os.environ.get("TTP_RL_CACHE")
    root = Path(base) if base else Path.home() / ".cache" / "ttp_rl"
    return root / "datasets"


def ensure_default_dataset(cache_dir: str | os.PathLike | None = None) -> Path:
    """The default synthetic dataset's folder, generating it on first use.

    The dataset lives at ``cache_dir / DEFAULT_VERSION`` (``cache_dir`` defaults to
    :func:`default_cache_dir`). If it is missing it is generated (:data:`DEFAULT_EPISODES`
    episodes, seed :data:`DEFAULT_SEED`) into a temporary sibling folder which is then renamed
    into place, so a crash never leaves a half-written dataset under the final name and
    concurrent callers end up sharing one complete copy.

    Generation uses worker processes started with ``spawn`` (see :func:`generate_dataset`), so
    a script that calls this at import time must do so under ``if __name__ == "__main__":``.
    """
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    final = root / DEFAULT_VERSION
    if (final / lf.INFO_PATH).exists():
        return final
    if final.exists():
        raise FileExistsError(
            f"{final} exists but holds no {lf.INFO_PATH}: not a complete dataset; delete it to "
            "let ensure_default_dataset regenerate it"
        )
    root.mkdir(parents=True, exist_ok=True)
    tmp = staging_dir(final)  # renamed into place once complete
    log.info("generating the default synthetic dataset into %s (first use)", final)
    generate_dataset(tmp, episodes=DEFAULT_EPISODES, seed=DEFAULT_SEED)
    return publish(tmp, final, marker=lf.INFO_PATH)  # another writer's copy wins a race


def main(argv: list[str] | None = None) -> int:
    """``python -m ttp_rl.data.synthetic --out DIR --episodes N --seed S``."""
    parser = argparse.ArgumentParser(description="Generate the synthetic H-Tac-like dataset.")
    parser.add_argument("--out", required=True, help="dataset folder to create")
    parser.add_argument("--episodes", type=int, default=DEFAULT_EPISODES)
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED)
    parser.add_argument("--image-size", type=int, default=DEFAULT_IMAGE_SIZE)
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS)
    parser.add_argument("--workers", type=int, default=None,
                        help="generator processes (default: min(2, cpu count))")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    generate_dataset(args.out, episodes=args.episodes, seed=args.seed, image_size=args.image_size,
                     fps=args.fps, workers=args.workers, overwrite=args.overwrite)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
