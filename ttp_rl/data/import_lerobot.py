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
import io
import logging
import os
import shutil
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from ttp_rl.data import lerobot_format as lf
from ttp_rl.keys import HAND_NAMES, NUM_TAXELS

__all__ = ["import_lerobot", "EMBODIMENTS_DIR", "main"]

log = logging.getLogger(__name__)
#: where a dataset keeps the embodiment files of its non-built-in embodiments.
EMBODIMENTS_DIR = "meta/embodiments"


def _decode_image(cell, *, file: str, episode: int, frame: int, key: str) -> np.ndarray:
    from PIL import Image

    data = cell.get("bytes") if isinstance(cell, dict) else None
    if not data:
        raise ValueError(f"{file}: episode {episode} frame {frame} key {key}: no image bytes "
                         f"(an image feature stored by path is not supported; expected PNG bytes)")
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))  # [H, W, 3] uint8


def _camera_frames(ds, episode: int, key: str) -> np.ndarray:
    """uint8 ``[T, H, W, 3]`` of a video or image feature."""
    if key in ds.video_keys:
        try:
            return ds.frames_numpy(episode, key)
        except ValueError as e:
            if "codec" in str(e).lower() or "decoder" in str(e).lower():
                raise ValueError(f"{e} (this PyAV build cannot decode it: install PyAV with "
                                 f"dav1d for AV1, e.g. pip install av>=12)") from e
            raise
    meta = ds.episodes[episode]
    table = ds._episode_table(meta)
    if key not in table.column_names:
        raise ValueError(f"{meta.data_file}: episode {episode} key {key}: missing column")
    cells = table.column(key).to_pylist()
    return np.stack([_decode_image(c, file=str(meta.data_file), episode=episode, frame=i,
                                   key=key) for i, c in enumerate(cells)])


def _native(ds, cols: Mapping[str, np.ndarray], key: str, emb, *, episode: int) -> torch.Tensor:
    """``[T, native_dim]`` float32 of feature ``key``, in unified space ``[T, 200]``."""
    file = str(ds.episodes[episode].data_file)
    x = cols[key]
    if x.ndim != 2 or x.shape[1] != emb.native_dim:
        raise ValueError(f"{file}: episode {episode} key {key}: shape {list(x.shape)}, expected "
                         f"[T, {emb.native_dim}] (embodiment {emb.name!r}: "
                         f"{', '.join(emb.native_names[:4])}, ...)")
    bad = ~np.isfinite(x)
    if bad.any():
        frame, dim = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{file}: episode {episode} frame {frame} key {key}: non-finite value "
                         f"{x[frame, dim]!r} in dim {dim} ({emb.native_names[dim]}); expected "
                         f"finite numbers")
    return emb.to_unified(torch.from_numpy(np.array(x, np.float32)), validate=False)  # a copy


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
    from ttp_rl.data.reader import open_dataset
    from ttp_rl.data.staging import staging_dir
    from ttp_rl.spaces.embodiment_file import embodiment_to_dict
    from ttp_rl.spaces.embodiments import BUILTIN_EMBODIMENTS, get_embodiment
    from ttp_rl.spaces.tactile_robot import embodiment_projector

    emb = get_embodiment(embodiment)
    ds = open_dataset(src)
    info = str(ds.root / lf.INFO_PATH)
    tactile = dict(tactile or {})
    for hand, key in tactile.items():
        if hand not in HAND_NAMES:
            raise ValueError(f"tactile: unknown hand {hand!r}; expected one of {HAND_NAMES}")
        if hand not in emb.tactile_hands:
            raise ValueError(f"tactile {hand}={key}: embodiment {emb.name!r} has no sensor on the "
                             f"{hand} hand (its tactile hands: {list(emb.tactile_hands)})")
    for role, key in (("state", state), ("action", action), *tactile.items()):
        if key not in ds.features:
            raise ValueError(f"{info}: key {key}: no such feature (given as {role}); features: "
                             f"{', '.join(ds.features)}")
    projector = embodiment_projector(emb) if tactile else None
    cameras = {lf.camera_of(k): k for k, s in ds.features.items()
               if k.startswith(lf.IMAGES_PREFIX) and (lf.is_video(s) or s.get("dtype") == "image")}
    sizes = {}
    for camera, key in cameras.items():
        h, w, _ = lf.feature_shape(ds.features[key])
        sizes[camera] = (h, w)
    dst = Path(dst)
    if dst.exists() and any(dst.iterdir()) and not overwrite:
        raise FileExistsError(f"{dst}: not empty; pass overwrite=True (--overwrite) to replace it")
    tmp = staging_dir(dst)  # renamed into place once complete: never a half-imported dataset
    try:
        root = _write(ds, tmp, emb=emb, state=state, action=action, tactile=tactile,
                      projector=projector, sizes=sizes, cameras=cameras)
        if emb.name not in BUILTIN_EMBODIMENTS:  # the dataset carries its embodiment's file
            import yaml

            folder = root / EMBODIMENTS_DIR
            folder.mkdir(parents=True, exist_ok=True)
            (folder / f"{emb.name}.yaml").write_text(yaml.safe_dump(embodiment_to_dict(emb),
                                                                    sort_keys=False))
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("imported %d episodes of %s as %s into %s", len(ds), ds.root, emb.name, dst)
    return dst


def _write(ds, root: Path, *, emb, state, action, tactile, projector, sizes, cameras) -> Path:
    from ttp_rl.data.writer import LeRobotWriter

    writer = LeRobotWriter(root, fps=ds.fps, features=lf.tactile_features(cameras=sizes),
                           embodiment=emb.name)
    available = torch.tensor([h in tactile for h in HAND_NAMES])  # [2] (left, right)
    for ep in range(len(ds)):
        cols = ds.numpy_columns(ep, [state, action, *tactile.values()])
        T = ds.episodes[ep].length
        frames = {lf.STATE: _native(ds, cols, state, emb, episode=ep),
                  lf.ACTION: _native(ds, cols, action, emb, episode=ep),
                  lf.STATE_MASK: emb.state_mask().expand(T, -1),  # [T, 200]
                  lf.ACTION_MASK: emb.action_mask().expand(T, -1),
                  lf.TACTILE_AVAILABLE: available.expand(T, -1)}  # [T, 2]
        for hand in HAND_NAMES:
            reading = torch.zeros(T, NUM_TAXELS)  # an unavailable hand: zeros, flagged so
            if hand in tactile:
                key = tactile[hand]
                raw = torch.from_numpy(np.array(cols[key], np.float32))  # a writable copy
                try:
                    reading = projector(raw.reshape(T, *raw.shape[1:]))  # [T, 351]
                except ValueError as e:
                    raise ValueError(f"{ds.episodes[ep].data_file}: episode {ep} key {key}: {e}") \
                        from None
            frames[lf.TACTILE_BY_HAND[hand]] = reading
        for camera, key in cameras.items():
            frames[lf.image_feature(camera)] = _camera_frames(ds, ep, key)
        writer.add_episode(frames, task=ds.task(ep))
    return writer.finalize()


def _pairs(items: list[str], what: str) -> dict[str, str]:
    out = {}
    for item in items:
        k, sep, v = item.partition("=")
        if not sep or not k or not v:
            raise SystemExit(f"--{what} {item!r}: expected NAME=FEATURE")
        out[k] = v
    return out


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
                   help="right=<feature> / left=<feature>: the native tactile feature of a hand")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    roles = _pairs(args.map, "map")
    unknown = set(roles) - {"state", "action"}
    if unknown:
        raise SystemExit(f"--map: unknown role(s) {sorted(unknown)}; expected state, action")
    try:
        import_lerobot(args.src, args.dst, embodiment=args.embodiment,
                       tactile=_pairs(args.tactile, "tactile"), overwrite=args.overwrite, **roles)
    except (ValueError, KeyError, FileNotFoundError, FileExistsError) as e:
        sys.stderr.write(f"import_lerobot: {e}\n")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
