"""A native LeRobot dataset seen in ttp_rl's unified spaces, mapped on the fly.

:class:`NativeView` wraps a :class:`~ttp_rl.data.reader.TactileDataset` whose state and action
are a robot's own vectors and presents what a ttp_rl dataset has: the unified 200-D state and
action (the embodiment's adapter), their masks (constants of the embodiment), the ``[2, 351]``
touch (each named native tactile feature through the embodiment's sensor projector) with its
availability (whether a hand's feature was named), and the cameras (video -- AV1 included --
and PNG image features). The importer (:mod:`ttp_rl.data.import_lerobot`), the checker
(``--embodiment``), the frame cache and the training samples (``data.embodiment=``) read
through it, so a dataset can be trained on without writing a converted copy.

>>> view = native_view("path/to/lerobot_ds", embodiment="franka_gripper")   # doctest: +SKIP
>>> view.numpy_columns(0)["observation.state"].shape                        # doctest: +SKIP
(120, 200)
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections.abc import Iterable, Mapping

import numpy as np
import torch

from ttp_rl.data import lerobot_format as lf
from ttp_rl.keys import ACTION_DIM, HAND_NAMES, NUM_TAXELS

__all__ = ["NativeView", "native_view", "is_native", "parse_pairs"]


def is_native(ds) -> bool:
    """Whether an opened dataset lacks ttp_rl's unified-space features (masks, availability)."""
    return not any(k in ds.features for k in (lf.STATE_MASK, lf.ACTION_MASK, lf.TACTILE_AVAILABLE))


def parse_pairs(items: Iterable[str], *, option: str) -> dict[str, str]:
    """Command-line ``NAME=FEATURE`` items (``--tactile right=...``, ``--map state=...``) -> a
    dict; a malformed one raises ``ValueError`` naming the option and the item."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not (sep and name and value):
            raise ValueError(f"--{option} {item!r}: expected NAME=FEATURE")
        out[name] = value
    return out


def native_view(root: str | os.PathLike, **mapping) -> NativeView:
    """:class:`NativeView` of the dataset at ``root`` (keyword arguments: the mapping)."""
    from ttp_rl.data.reader import open_dataset

    return NativeView(open_dataset(root), **mapping)


class NativeView:
    """A native dataset read as a ttp_rl one (the subset of ``TactileDataset``'s interface the
    checker, the frame cache and the importer use).

    Args:
        dataset: the opened native dataset.

    Keyword Args:
        embodiment: a registered name or an embodiment file (``.yaml``).
        state / action: the native state and action features (``[native_dim]`` each).
        tactile: hand (``left`` / ``right``) -> the native tactile feature its sensor reads
            (``"<feature>"``, or ``"<feature>:<sensor kind>"``, the kind checked against the
            embodiment's); hands not named have no touch (availability False). Without it, ttp_rl's own
            ``observation.tactile.<hand>`` ``[351]`` features are taken as they are (available).

    A state or action of 200 dims where the embodiment's native vector is shorter is taken as
    already unified (only the masks missing), its unused dims checked to be zero.
    """

    def __init__(self, dataset, *, embodiment: str, state: str = "observation.state",
                 action: str = "action", tactile: Mapping[str, str] | None = None) -> None:
        from ttp_rl.spaces.embodiments import get_embodiment
        from ttp_rl.spaces.tactile_robot import embodiment_projector

        self.source = dataset
        self.emb = get_embodiment(embodiment)
        self.state_key, self.action_key = state, action
        self.tactile = {}
        for hand, value in dict(tactile or {}).items():  # "<feature>" or "<feature>:<sensor kind>"
            key, _, kind = str(value).partition(":")
            if kind and kind != self.emb.tactile_sensor:
                raise ValueError(f"tactile {hand}={value}: embodiment {self.emb.name!r} has a "
                                 f"{self.emb.tactile_sensor!r} sensor, not {kind!r} (describe "
                                 "your sensor in an embodiment file)")
            self.tactile[hand] = key
        #: hands whose reading is already ttp_rl's [351] feature (a dataset with the unified
        #: touch but no availability flags): used as is, available
        self.unified_touch = [] if self.tactile else [
            h for h in HAND_NAMES if lf.TACTILE_BY_HAND[h] in dataset.features
            and lf.feature_shape(dataset.features[lf.TACTILE_BY_HAND[h]]) == (NUM_TAXELS,)]
        info = str(dataset.root / lf.INFO_PATH)
        for hand, key in self.tactile.items():
            if hand not in HAND_NAMES:
                raise ValueError(f"tactile: unknown hand {hand!r}; expected one of {HAND_NAMES}")
            if hand not in self.emb.tactile_hands:
                raise ValueError(f"tactile {hand}={key}: embodiment {self.emb.name!r} has no sensor "
                                 f"on the {hand} hand (its tactile hands: "
                                 f"{list(self.emb.tactile_hands)})")
        for role, key in (("state", state), ("action", action), *self.tactile.items()):
            if key not in dataset.features:
                raise ValueError(f"{info}: key {key}: no such feature (given as {role}); "
                                 f"features: {', '.join(dataset.features)}")
        self.projector = embodiment_projector(self.emb) if self.tactile else None
        self.cameras = {k: s for k, s in dataset.features.items() if k.startswith(lf.IMAGES_PREFIX)
                        and (lf.is_video(s) or s.get("dtype") == "image")}
        sizes = {lf.camera_of(k): tuple(lf.feature_shape(s)[:2]) for k, s in self.cameras.items()}
        self.root, self.info, self.version = dataset.root, dataset.info, dataset.version
        self.fps, self.tasks, self.episodes = dataset.fps, dataset.tasks, dataset.episodes
        self.num_frames = dataset.num_frames
        self.features = {**lf.tactile_features(cameras=sizes), **lf.DEFAULT_FEATURES}
        self.video_keys = list(self.cameras)
        #: what the frame cache's key adds: the mapping
        self.cache_tag = hashlib.sha256(json.dumps(
            [self.emb.name, state, action, sorted(self.tactile.items())]).encode()).hexdigest()[:12]

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def numeric_features(self) -> dict[str, dict]:
        return {k: s for k, s in self.features.items() if not lf.is_video(s)}

    def task(self, episode: int) -> str:
        return self.source.task(episode)

    # -- what the checker and the frame cache ask of a dataset: the source's own problems, and
    # those of the mapped columns
    @property
    def metadata_problems(self) -> list:
        return self.source.metadata_problems

    def row_count_problems(self) -> list:
        return self.source.row_count_problems()

    def _native_names(self, names: Iterable[str] = ()) -> list[str]:
        return list(dict.fromkeys([self.state_key, self.action_key, *self.tactile.values(),
                                   *(lf.TACTILE_BY_HAND[h] for h in self.unified_touch),
                                   *(n for n in names if n in lf.DEFAULT_FEATURES)]))

    def episode_problems(self, episode: int, columns: dict[str, np.ndarray],
                         names: Iterable[str] | None = None) -> list:
        """The source episode's problems (its native columns, bookkeeping, undeclared columns)
        and the mapped ``columns``' (shapes, finite values, touch in [0, 1])."""
        names = list(self.numeric_features) if names is None else list(names)
        native = self._native_names(names)
        out = self.source.episode_problems(
            episode, self.source.numpy_columns(episode, native, validate=False), native)
        specs = {n: self.features[n] for n in columns
                 if n in self.features and n not in lf.DEFAULT_FEATURES}
        out += lf.column_problems(columns, specs, file=str(self.episodes[episode].data_file),
                                  episode=episode, length=self.episodes[episode].length)
        return out

    def embodiment(self, episode: int) -> str:
        return self.emb.name

    def _unified(self, x: np.ndarray, key: str, episode: int) -> np.ndarray:
        file = str(self.episodes[episode].data_file)
        if x.ndim == 2 and x.shape[1] == ACTION_DIM != self.emb.native_dim:
            # already in the unified space, only the masks missing: the embodiment's unused dims
            # must be zero (nothing on them would be silently dropped)
            stray = x[:, ~self.emb.state_mask().numpy()] != 0
            if stray.any():
                frame = int(np.flatnonzero(stray.any(1))[0])
                dims = np.flatnonzero(~self.emb.state_mask().numpy())[stray[frame]].tolist()
                raise ValueError(f"{file}: episode {episode} frame {frame} key {key}: a 200-dim "
                                 f"(unified) vector with values on dims {dims[:8]} that embodiment "
                                 f"{self.emb.name!r} does not use; expected zeros there")
            return np.array(x, np.float32)
        if x.ndim != 2 or x.shape[1] != self.emb.native_dim:
            raise ValueError(f"{file}: episode {episode} key {key}: shape {list(x.shape)}, expected "
                             f"[T, {self.emb.native_dim}] (embodiment {self.emb.name!r}: "
                             f"{', '.join(self.emb.native_names[:4])}, ...)")
        bad = ~np.isfinite(x)
        if bad.any():
            frame, dim = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{file}: episode {episode} frame {frame} key {key}: non-finite value "
                             f"{x[frame, dim]!r} in dim {dim} ({self.emb.native_names[dim]}); "
                             "expected finite numbers")
        native = torch.from_numpy(np.array(x, np.float32))  # a writable copy
        return self.emb.to_unified(native, validate=False).numpy()  # [T, 200]

    def numpy_columns(self, episode: int, names: Iterable[str] | None = None, *,
                      validate: bool = True) -> dict[str, np.ndarray]:
        """The episode's unified columns (``names``: default every numeric feature)."""
        names = list(self.numeric_features) if names is None else list(names)
        books = [n for n in names if n in lf.DEFAULT_FEATURES]
        cols = self.source.numpy_columns(episode, self._native_names(names), validate=validate)
        T = self.episodes[episode].length
        out: dict[str, np.ndarray] = {k: cols[k] for k in books if k in cols}
        out[lf.STATE] = self._unified(cols[self.state_key], self.state_key, episode)
        out[lf.ACTION] = self._unified(cols[self.action_key], self.action_key, episode)
        out[lf.STATE_MASK] = np.broadcast_to(self.emb.state_mask().numpy(), (T, 200))
        out[lf.ACTION_MASK] = np.broadcast_to(self.emb.action_mask().numpy(), (T, 200))
        out[lf.TACTILE_AVAILABLE] = np.broadcast_to(
            np.array([h in self.tactile or h in self.unified_touch for h in HAND_NAMES]),
            (T, len(HAND_NAMES)))
        for hand in HAND_NAMES:
            reading = np.zeros((T, NUM_TAXELS), np.float32)  # unavailable: zeros, flagged so
            if hand in self.unified_touch:
                reading = np.array(cols[lf.TACTILE_BY_HAND[hand]], np.float32)  # [T, 351]
            elif hand in self.tactile:
                key = self.tactile[hand]
                try:
                    reading = self.projector(torch.from_numpy(np.array(cols[key], np.float32)))
                except ValueError as e:
                    raise ValueError(f"{self.episodes[episode].data_file}: episode {episode} key "
                                     f"{key}: {e}") from None
                reading = reading.numpy()
            out[lf.TACTILE_BY_HAND[hand]] = reading
        return {k: v for k, v in out.items() if k in names}

    def frames_numpy(self, episode: int, key: str) -> np.ndarray:
        """uint8 ``[T, H, W, 3]`` of a camera (a video or a PNG image feature)."""
        if key not in self.cameras:
            raise KeyError(f"{key!r} is not a camera of {str(self.root)!r}; cameras: "
                           f"{self.video_keys}")
        if lf.is_video(self.cameras[key]):
            return self.source.frames_numpy(episode, key)
        from PIL import Image

        meta = self.episodes[episode]
        cells = self.source.episode_table(episode).column(key).to_pylist()
        frames = []
        for i, cell in enumerate(cells):
            data = cell.get("bytes") if isinstance(cell, dict) else None
            if not data:
                raise ValueError(f"{meta.data_file}: episode {episode} frame {i} key {key}: no "
                                 "image bytes (expected PNG bytes; images stored by path are "
                                 "not supported)")
            frames.append(np.asarray(Image.open(io.BytesIO(data)).convert("RGB")))
        return np.stack(frames)  # [T, H, W, 3]

    def frames(self, episode: int, key: str) -> torch.Tensor:
        return torch.from_numpy(self.frames_numpy(episode, key))
