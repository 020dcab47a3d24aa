"""ttp_rl's LeRobot dataset schema: feature names, on-disk paths, and per-episode value checks.

LeRobot has no tactile feature type, so ttp_rl stores tactile as plain float features (as the
paper's InternData-Tac does), one per hand, plus a per-hand availability flag. The unified
200-dim state/action (paper Table "Semantic organization of the 200-dimensional action space")
come with boolean masks of the dims the embodiment uses. MANO parameters are optional features
(present for human data). Everything else follows LeRobot's own layout:

- v3.0 (written and read): ``meta/info.json``, ``meta/stats.json``, ``meta/tasks.parquet``,
  ``meta/episodes/chunk-XXX/file-XXX.parquet``, ``data/chunk-XXX/file-XXX.parquet`` and
  ``videos/<video_key>/chunk-XXX/file-XXX.mp4`` (several episodes back to back per file).
- v2.1 (read; also written on request, for tests and exports): one parquet and one mp4 per
  episode, ``meta/episodes.jsonl``, ``meta/tasks.jsonl``, ``meta/episodes_stats.jsonl``.

A feature spec is LeRobot's dict ``{"dtype": ..., "shape": [...], "names": ...}``; videos have
``dtype == "video"`` and shape ``[H, W, 3]`` (HWC uint8 frames).

>>> from ttp_rl.data import lerobot_format as lf
>>> feats = lf.tactile_features(cameras={"ego": (64, 64)}, mano_sides=("right",))
>>> feats[lf.TACTILE_LEFT]["shape"], feats[lf.image_feature("ego")]["shape"]
([351], [64, 64, 3])
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ttp_rl.keys import ACTION_DIM, HAND_NAMES, NUM_HANDS, NUM_TAXELS

__all__ = [
    "CODEBASE_VERSION",
    "READ_VERSIONS",
    "IMAGES_PREFIX",
    "STATE",
    "STATE_MASK",
    "ACTION",
    "ACTION_MASK",
    "TACTILE_LEFT",
    "TACTILE_RIGHT",
    "TACTILE_BY_HAND",
    "TACTILE_AVAILABLE",
    "MANO_FIELDS",
    "TIMESTAMP",
    "FRAME_INDEX",
    "EPISODE_INDEX",
    "INDEX",
    "TASK_INDEX",
    "DEFAULT_FEATURES",
    "TTP_INFO_KEY",
    "EMBODIMENT_COLUMN",
    "VIDEO_SHA256_KEY",
    "file_sha256",
    "INFO_PATH",
    "STATS_PATH",
    "V3_DATA_PATH",
    "V3_VIDEO_PATH",
    "V3_EPISODES_PATH",
    "V3_TASKS_PATH",
    "V21_DATA_PATH",
    "V21_VIDEO_PATH",
    "V21_EPISODES_PATH",
    "V21_TASKS_PATH",
    "V21_EPISODES_STATS_PATH",
    "Problem",
    "DatasetError",
    "MissingFileError",
    "image_feature",
    "camera_of",
    "mano_feature",
    "is_video",
    "feature_shape",
    "numpy_dtype",
    "value_range",
    "tactile_features",
    "column_problems",
]

CODEBASE_VERSION = "v3.0"
#: On-disk versions :func:`ttp_rl.data.reader.open_dataset` reads.
READ_VERSIONS = ("v2.1", "v3.0")

# -- Feature names ---------------------------------------------------------------------------
IMAGES_PREFIX = "observation.images."
#: float32 [200]: unified state s_t.
STATE = "observation.state"
#: bool [200]: True on the state dims the embodiment uses.
STATE_MASK = "observation.state_mask"
#: float32 [200]: unified action a_t.
ACTION = "action"
#: bool [200]: True on the action dims the embodiment uses.
ACTION_MASK = "action_mask"
#: float32 [351]: left-hand unified tactile reading, in [0, 1].
TACTILE_LEFT = "observation.tactile.left"
#: float32 [351]: right-hand unified tactile reading, in [0, 1].
TACTILE_RIGHT = "observation.tactile.right"
#: hand name -> tactile feature, in :data:`ttp_rl.keys.HAND_NAMES` order.
TACTILE_BY_HAND: dict[str, str] = {"left": TACTILE_LEFT, "right": TACTILE_RIGHT}
#: bool [2]: (left, right) hand carries a sensor.
TACTILE_AVAILABLE = "observation.tactile.available"
#: MANO field -> size; features are ``observation.mano.<side>.<field>`` float32.
MANO_FIELDS: dict[str, int] = {"transl": 3, "global_orient": 3, "betas": 10, "hand_pose": 45}

# LeRobot's per-frame bookkeeping columns.
TIMESTAMP = "timestamp"
FRAME_INDEX = "frame_index"
EPISODE_INDEX = "episode_index"
INDEX = "index"
TASK_INDEX = "task_index"
DEFAULT_FEATURES: dict[str, dict] = {
    TIMESTAMP: {"dtype": "float32", "shape": [1], "names": None},
    FRAME_INDEX: {"dtype": "int64", "shape": [1], "names": None},
    EPISODE_INDEX: {"dtype": "int64", "shape": [1], "names": None},
    INDEX: {"dtype": "int64", "shape": [1], "names": None},
    TASK_INDEX: {"dtype": "int64", "shape": [1], "names": None},
}

#: ttp_rl's own entry in info.json (embodiments, unified-space sizes).
TTP_INFO_KEY = "ttp_rl"
#: Per-episode embodiment name column / field in the episodes metadata.
EMBODIMENT_COLUMN = "embodiment"
#: Field of info.json's ttp_rl entry: video file (relative to the root) -> its sha256 (hex).
VIDEO_SHA256_KEY = "video_sha256"

# -- Paths -----------------------------------------------------------------------------------
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
V3_EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_TASKS_PATH = "meta/tasks.parquet"
V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V21_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
V21_EPISODES_PATH = "meta/episodes.jsonl"
V21_TASKS_PATH = "meta/tasks.jsonl"
V21_EPISODES_STATS_PATH = "meta/episodes_stats.jsonl"


def image_feature(camera: str) -> str:
    """``observation.images.<camera>``."""
    return IMAGES_PREFIX + camera


def camera_of(feature: str) -> str:
    """Inverse of :func:`image_feature`."""
    if not feature.startswith(IMAGES_PREFIX):
        raise ValueError(f"feature {feature!r} is not a camera feature ({IMAGES_PREFIX}<camera>)")
    return feature[len(IMAGES_PREFIX) :]


def mano_feature(side: str, field: str) -> str:
    """``observation.mano.<side>.<field>`` for ``side`` in HAND_NAMES, ``field`` in MANO_FIELDS."""
    if side not in HAND_NAMES:
        raise ValueError(f"unknown hand side {side!r}; expected one of {HAND_NAMES}")
    if field not in MANO_FIELDS:
        raise ValueError(f"unknown MANO field {field!r}; expected one of {tuple(MANO_FIELDS)}")
    return f"observation.mano.{side}.{field}"


def file_sha256(path) -> str:
    """The sha256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def is_video(spec: Mapping) -> bool:
    return spec.get("dtype") == "video"


def feature_shape(spec: Mapping) -> tuple[int, ...]:
    """The per-frame shape of a feature (``[H, W, 3]`` for a video)."""
    return tuple(int(s) for s in spec["shape"])


def numpy_dtype(spec: Mapping) -> np.dtype:
    """The numpy dtype of one frame of a feature (``uint8`` for a video)."""
    return np.dtype("uint8") if is_video(spec) else np.dtype(spec["dtype"])


def value_range(name: str) -> tuple[float, float] | None:
    """The closed range a feature's values must lie in, or None (tactile is in [0, 1])."""
    return (0.0, 1.0) if name in TACTILE_BY_HAND.values() else None


def tactile_features(
    *,
    cameras: Mapping[str, tuple[int, int]] | None = None,
    mano_sides: Iterable[str] = (),
    extra: Mapping[str, Mapping] | None = None,
) -> dict[str, dict]:
    """ttp_rl's standard feature set (without LeRobot's bookkeeping columns; the writer adds them).

    Keyword Args:
        cameras: camera name -> (height, width) of its video; default ``{"ego": (64, 64)}``.
            Pass ``{}`` for a dataset without video.
        mano_sides: hands with MANO fields (``("left", "right")`` for bimanual human data).
        extra: further LeRobot feature specs to add (name -> spec).

    Returns:
        feature name -> LeRobot feature spec.
    """
    cameras = {"ego": (64, 64)} if cameras is None else dict(cameras)
    feats: dict[str, dict] = {}
    for cam, hw in cameras.items():
        h, w = (int(x) for x in hw)
        feats[image_feature(cam)] = {
            "dtype": "video",
            "shape": [h, w, 3],
            "names": ["height", "width", "channels"],
        }
    dim_names = [f"u{i}" for i in range(ACTION_DIM)]
    feats[STATE] = {"dtype": "float32", "shape": [ACTION_DIM], "names": dim_names}
    feats[STATE_MASK] = {"dtype": "bool", "shape": [ACTION_DIM], "names": dim_names}
    feats[ACTION] = {"dtype": "float32", "shape": [ACTION_DIM], "names": dim_names}
    feats[ACTION_MASK] = {"dtype": "bool", "shape": [ACTION_DIM], "names": dim_names}
    for name in TACTILE_BY_HAND.values():
        feats[name] = {"dtype": "float32", "shape": [NUM_TAXELS], "names": None}
    feats[TACTILE_AVAILABLE] = {"dtype": "bool", "shape": [NUM_HANDS], "names": list(HAND_NAMES)}
    for side in mano_sides:
        for field, size in MANO_FIELDS.items():
            feats[mano_feature(side, field)] = {"dtype": "float32", "shape": [size], "names": None}
    for name, spec in (extra or {}).items():
        feats[name] = dict(spec)
    return feats


@dataclass(frozen=True)
class Problem:
    """One defect of a dataset, located as precisely as known (None where not applicable)."""

    file: str
    message: str
    episode: int | None = None
    frame: int | None = None
    key: str | None = None

    def __str__(self) -> str:
        where = []
        if self.episode is not None:
            where.append(f"episode {self.episode}")
        if self.frame is not None:
            where.append(f"frame {self.frame}")
        if self.key is not None:
            where.append(f"key {self.key}")
        message = one_line(self.message)  # a library's error text may hold line breaks
        if not where:
            return f"{self.file}: {message}"
        return f"{self.file}: {' '.join(where)}: {message}"


class DatasetError(ValueError):
    """A corrupt or inconsistent dataset file (raised by the reader and the frame cache).

    Args:
        problems: what is wrong (at least one :class:`Problem`, or a message).

    Attributes:
        problems: every problem found; the message is one line: the first of them (naming file,
            episode, frame and key where known) and how many more there are.
    """

    def __init__(self, problems: Problem | Sequence[Problem] | str) -> None:
        if isinstance(problems, str):
            problems = [Problem("", problems)]
        self.problems = [problems] if isinstance(problems, Problem) else list(problems)
        first = self.problems[0]
        text = str(first) if first.file else first.message
        more = len(self.problems) - 1
        super().__init__(one_line(text) + (f" (and {more} more problem(s))" if more else ""))


class MissingFileError(DatasetError, FileNotFoundError):
    """A file the dataset needs (or its metadata points at) does not exist."""


def one_line(text: str) -> str:
    """``text`` with its line breaks (e.g. of a library's error) folded into spaces."""
    return re.sub(r"\s*\n\s*", " ", text.strip())


def column_problems(
    columns: Mapping[str, np.ndarray],
    features: Mapping[str, Mapping],
    *,
    file: str,
    episode: int,
    length: int,
    frame_offset: int = 0,
) -> list[Problem]:
    """Check one episode's numeric columns against the feature specs.

    Checks presence, per-frame shape, length, dtype class, finiteness and value range of every
    non-video feature in ``features``. Frames are reported relative to the episode start
    (``frame_offset`` is added, for callers checking a slice).

    Args:
        columns: feature name -> array ``[T, *shape]`` (``T`` frames of the episode).
        features: feature name -> LeRobot spec.

    Keyword Args:
        file: the file the columns came from (named in each problem).
        episode: the episode index (named in each problem).
        length: the episode length the metadata promises.
        frame_offset: added to the reported frame numbers.

    Returns:
        The problems found (empty when clean).
    """
    problems: list[Problem] = []
    for name, spec in features.items():
        if is_video(spec):
            continue
        if name not in columns:
            problems.append(Problem(file, "missing column", episode, None, name))
            continue
        arr = np.asarray(columns[name])
        shape = feature_shape(spec)
        if shape == (1,) and arr.ndim == 1:
            arr = arr[:, None]
        if arr.shape[1:] != shape:
            problems.append(
                Problem(file, f"wrong shape: expected [T, {', '.join(map(str, shape))}], "
                        f"got {list(arr.shape)}", episode, None, name)
            )
            continue
        if arr.shape[0] != length:
            problems.append(
                Problem(file, f"wrong length: metadata says {length} frames, column has "
                        f"{arr.shape[0]}", episode, None, name)
            )
        want = numpy_dtype(spec)
        if want.kind != arr.dtype.kind and not (want.kind in "fiu" and arr.dtype.kind in "fiu"):
            problems.append(
                Problem(file, f"wrong dtype: expected {want}, got {arr.dtype}", episode, None, name)
            )
            continue
        width = int(np.prod(shape))  # explicit: a column of 0 rows has no -1 to infer
        if arr.dtype.kind == "f":
            bad = ~np.isfinite(arr).reshape(arr.shape[0], width).all(axis=1)
            if bad.any():
                frames = np.flatnonzero(bad)
                problems.append(
                    Problem(file, f"non-finite values (NaN or inf) in {frames.size} frame(s)"
                            f"{_more(frames)}", episode, int(frames[0]) + frame_offset, name)
                )
            rng = value_range(name)
            if rng is not None:
                with np.errstate(invalid="ignore"):
                    out = ((arr < rng[0]) | (arr > rng[1])).reshape(arr.shape[0], width)
                rows = np.flatnonzero(out.any(axis=1))
                if rows.size:
                    r = rows[0]
                    vals = arr.reshape(arr.shape[0], width)[r][out[r]]
                    problems.append(
                        Problem(file, f"values outside [{rng[0]:g}, {rng[1]:g}] in {rows.size} "
                                f"frame(s){_more(rows)}, e.g. {float(vals[0])!r}", episode,
                                int(r) + frame_offset, name)
                    )
    return problems


def _more(frames: np.ndarray) -> str:
    """`` (frames 3, 4, 9, ...)`` for a list of bad frames."""
    if frames.size <= 1:
        return ""
    shown = ", ".join(str(int(f)) for f in frames[:5])
    return f" (frames {shown}{', ...' if frames.size > 5 else ''})"
