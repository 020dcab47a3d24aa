"""Import a native LeRobot dataset into ttp_rl's unified spaces.

A LeRobot dataset (v3.0 or v2.1, as LeRobot 0.4 writes it) stores a robot's own state and action
vectors (a 7-joint arm and a 6-DoF hand, a 14-D bimanual gripper set-up ...) and, at best, its
own tactile arrays. ttp_rl trains on the unified 200-D vectors with their masks and on the
``[2, 351]`` MANO-surface touch. Only the embodiment is really missing: its adapter
(:mod:`ttp_rl.spaces.embodiments`, a built-in or your own embodiment file) places the native
vectors in the unified slots, its masks are constants, its sensor's projector
(:func:`ttp_rl.spaces.tactile_robot.embodiment_projector`) maps each native tactile feature onto
its hand's taxels, and a hand's availability is whether a tactile feature was given for it::

    python -m ttp_rl.data.import_lerobot SRC DST --embodiment franka_gripper
    python -m ttp_rl.data.import_lerobot SRC DST --embodiment my_robot.yaml \\
        --map state=observation.state --map action=action \\
        --tactile right=observation.tactile.right_grid

Cameras (``observation.images.*``, video -- AV1 included, decoded with PyAV's dav1d -- or image
features) are decoded and re-encoded; the per-feature statistics are recomputed in the unified
space by the writer. A custom embodiment's file is stored in the dataset
(``meta/embodiments/<name>.yaml``), so the dataset reads anywhere. Every problem raises
``ValueError`` naming the file, episode, frame and key, and what was expected.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
from collections.abc import Mapping
from pathlib import Path

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.native import parse_pairs

__all__ = ["import_lerobot", "EMBODIMENTS_DIR", "main"]

log = logging.getLogger(__name__)
#: where a dataset keeps the embodiment files of its non-built-in embodiments.
EMBODIMENTS_DIR = "meta/embodiments"


def import_lerobot(src: str | os.PathLike, dst: str | os.PathLike, *, embodiment: str,
                   state: str = "observation.state", action: str = "action",
                   tactile: Mapping[str, str] | None = None, overwrite: bool = False) -> Path:
    """Write the ttp_rl dataset ``dst`` from the native LeRobot dataset ``src``.

    Args:
        src: a LeRobot dataset folder (v3.0 or v2.1) in the embodiment's native units.
        dst: the ttp_rl dataset to write (v3.0).

    Keyword Args:
        embodiment: a registered name or an embodiment file (``.yaml``).
        state / action: the native state and action features (``[native_dim]`` each).
        tactile: hand (``left`` / ``right``) -> the native tactile feature its sensor reads
            (projected by the embodiment's sensor); hands not named have no touch.
        overwrite: replace a non-empty ``dst``.

    Returns:
        ``dst``.
    """
    from ttp_rl.data.native import native_view
    from ttp_rl.data.staging import staging_dir
    from ttp_rl.spaces.embodiment_file import embodiment_to_dict
    from ttp_rl.spaces.embodiments import BUILTIN_EMBODIMENTS

    view = native_view(src, embodiment=embodiment, state=state, action=action, tactile=tactile)
    dst = Path(dst)
    if dst.exists() and any(dst.iterdir()) and not overwrite:
        raise FileExistsError(f"{dst}: not empty; pass overwrite=True (--overwrite) to replace it")
    tmp = staging_dir(dst)  # renamed into place once complete: never a half-imported dataset
    try:
        _write(view, tmp)
        if view.emb.name not in BUILTIN_EMBODIMENTS:  # the dataset carries its embodiment's file
            import yaml

            folder = tmp / EMBODIMENTS_DIR
            folder.mkdir(parents=True, exist_ok=True)
            (folder / f"{view.emb.name}.yaml").write_text(
                yaml.safe_dump(embodiment_to_dict(view.emb), sort_keys=False))
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("imported %d episodes of %s as %s into %s", len(view), view.root, view.emb.name, dst)
    return dst


def _write(view, root: Path) -> Path:
    from ttp_rl.data.writer import LeRobotWriter

    writer = LeRobotWriter(root, fps=view.fps, embodiment=view.emb.name,
                           features={k: s for k, s in view.features.items()
                                     if k not in lf.DEFAULT_FEATURES})
    keys = [k for k in view.numeric_features if k not in lf.DEFAULT_FEATURES]
    for ep in range(len(view)):
        frames = view.numpy_columns(ep, keys)
        for key in view.video_keys:
            frames[lf.image_feature(lf.camera_of(key))] = view.frames_numpy(ep, key)
        writer.add_episode(frames, task=view.task(ep))
    return writer.finalize()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ttp_rl.data.import_lerobot",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("src", help="a native LeRobot dataset folder (v3.0 or v2.1)")
    p.add_argument("dst", help="the ttp_rl dataset to write")
    p.add_argument("--embodiment", required=True,
                   help="a registered embodiment name or an embodiment file (.yaml)")
    p.add_argument("--map", action="append", default=[], metavar="ROLE=FEATURE",
                   help="state=... / action=... (defaults: observation.state, action)")
    p.add_argument("--tactile", action="append", default=[], metavar="HAND=FEATURE",
                   help="right=<feature>[:<sensor kind>]: the native tactile feature of a hand")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        roles = parse_pairs(args.map, option="map")
        tactile = parse_pairs(args.tactile, option="tactile")
    except ValueError as e:
        p.error(str(e))
    unknown = set(roles) - {"state", "action"}
    if unknown:
        p.error(f"--map: unknown role(s) {sorted(unknown)}; expected state, action")
    try:
        import_lerobot(args.src, args.dst, embodiment=args.embodiment, tactile=tactile,
                       overwrite=args.overwrite, **roles)
    except (ValueError, KeyError, FileNotFoundError, FileExistsError) as e:
        sys.stderr.write(f"import_lerobot: {e}\n")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
