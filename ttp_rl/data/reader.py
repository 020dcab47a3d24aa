"""Read LeRobot datasets (v3.0 and v2.1) episode by episode: numeric columns, video frames, tasks.

:func:`open_dataset` parses the metadata only (cheap); columns and frames are read on demand and
checked against the schema (shape, length, finiteness, tactile range, video frame count): bad data
raises ``ValueError`` naming the file, episode, frame and key, never returns silently.

torchrl's own reader (:class:`torchrl.data.datasets.LeRobotExperienceReplay`) reads these folders
too (tested), but only through a Hugging Face hub snapshot and the ``datasets`` package, and as a
flat replay buffer without ttp_rl's features checked; this reader works on any local folder with
pyarrow and PyAV alone, per episode.

The per-episode embodiment is ttp_rl's ``embodiment`` column of the episodes metadata; for a
dataset written elsewhere it falls back to the single embodiment of info.json's ``ttp_rl``
entry, else to ``robot_type`` (the caller validates the name against the registry).

>>> from ttp_rl.data.reader import open_dataset
>>> ds = open_dataset("path/to/dataset")                       # doctest: +SKIP
>>> cols = ds.columns(0)            # {"observation.state": float32 [T, 200], ...}  # doctest: +SKIP
>>> ego = ds.frames(0, "observation.images.ego")               # uint8 [T, H, W, 3]  # doctest: +SKIP
>>> ds.task(0), ds.embodiment(0)                                # doctest: +SKIP
('pick up the cup', 'human_mano')
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.video import decode_frames

__all__ = ["EpisodeMeta", "TactileDataset", "open_dataset", "arrow_to_numpy"]


@dataclass(frozen=True)
class EpisodeMeta:
    """Where one episode lives.

    Attributes:
        index: episode index.
        length: number of frames.
        tasks: its task strings (the first is the instruction).
        embodiment: registry name, or None when the dataset does not say.
        data_file: the parquet file holding its rows.
        videos: video feature -> (mp4 file, index of the episode's first frame in that file).
    """

    index: int
    length: int
    tasks: tuple[str, ...]
    embodiment: str | None
    data_file: Path
    videos: dict[str, tuple[Path, int]] = field(default_factory=dict)


def arrow_to_numpy(column: pa.ChunkedArray | pa.Array, *, file: str, key: str) -> np.ndarray:
    """An Arrow column -> numpy: scalars ``[T]``, (fixed-size or uniform) lists ``[T, n]``."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    n = len(arr)
    if pa.types.is_fixed_size_list(arr.type) or pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        if arr.null_count:
            raise ValueError(f"{file}: key {key}: {arr.null_count} null row(s)")
        if pa.types.is_fixed_size_list(arr.type):
            width = arr.type.list_size
        else:
            lengths = arr.value_lengths().to_numpy(zero_copy_only=False)
            if n and (lengths != lengths[0]).any():
                bad = int(np.flatnonzero(lengths != lengths[0])[0])
                raise ValueError(
                    f"{file}: row {bad} key {key}: list of length {int(lengths[bad])}, other rows have {int(lengths[0])}"
                )
            width = int(lengths[0]) if n else 0
        flat = arr.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(n, width)  # [T, n]
    if arr.null_count:
        raise ValueError(f"{file}: key {key}: {arr.null_count} null row(s)")
    return arr.to_numpy(zero_copy_only=False)


def _read_parquet(path: Path, columns: list[str] | None = None) -> pa.Table:
    if not path.exists():
        raise FileNotFoundError(f"{path}: data file is missing")
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError) as err:
        raise ValueError(f"{path}: unreadable parquet file (truncated or corrupt?): {err}") from err


class TactileDataset:
    """A LeRobot dataset on disk (v3.0 or v2.1), read per episode.

    Args:
        root: the dataset folder (holding ``meta/info.json``).

    Attributes:
        root, info (the parsed info.json), version, fps, features (name -> spec, including
        LeRobot's bookkeeping columns), video_keys, tasks (task_index -> string),
        episodes (list of :class:`EpisodeMeta`, by episode index), num_frames.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        info_path = self.root / lf.INFO_PATH
        if not info_path.exists():
            raise FileNotFoundError(
                f"{info_path}: missing; {str(self.root)!r} is not a finalized LeRobot dataset "
                "(a writer that did not call finalize() leaves no info.json)"
            )
        try:
            self.info = json.loads(info_path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{info_path}: not valid JSON: {err}") from err
        self.version = str(self.info.get("codebase_version", ""))
        if self.version not in lf.READ_VERSIONS:
            raise ValueError(
                f"{info_path}: codebase_version {self.version!r} is not supported; expected one of {lf.READ_VERSIONS}"
            )
        try:
            self.fps = float(self.info["fps"])
            self.features: dict[str, dict] = dict(self.info["features"])
        except KeyError as err:
            raise ValueError(f"{info_path}: missing field {err.args[0]!r}") from None
        self.video_keys = [k for k, s in self.features.items() if lf.is_video(s)]
        self.tasks = self._load_tasks()
        self.episodes = self._load_episodes()
        self.num_frames = sum(e.length for e in self.episodes)
        self._table_cache: tuple[Path, pa.Table] | None = None
        self._register_embodiments()

    def _register_embodiments(self) -> None:
        """Register the embodiment files the dataset carries (``meta/embodiments/*.yaml``,
        written by the importer for an embodiment that is not built in)."""
        folder = self.root / "meta" / "embodiments"
        if folder.is_dir():
            from ttp_rl.spaces.embodiments import load_embodiment

            for path in sorted(folder.glob("*.yaml")):
                load_embodiment(path)

    # -- metadata -------------------------------------------------------------------------------
    def _load_tasks(self) -> dict[int, str]:
        meta = self.root / "meta"
        if self.version == "v3.0":
            table = _read_parquet(meta / "tasks.parquet")
            rows = table.to_pylist()
            key = "task" if "task" in table.column_names else "__index_level_0__"
            return {int(r["task_index"]): str(r[key]) for r in rows}
        path = self.root / lf.V21_TASKS_PATH
        if not path.exists():
            raise FileNotFoundError(f"{path}: tasks file is missing")
        return {int(r["task_index"]): str(r["task"]) for r in _jsonl(path)}

    def _default_embodiment(self) -> str | None:
        names = self.info.get(lf.TTP_INFO_KEY, {}).get("embodiments", [])
        if len(names) == 1:
            return str(names[0])
        return self.info.get("robot_type")

    def _load_episodes(self) -> list[EpisodeMeta]:
        default_emb = self._default_embodiment()
        chunks = int(self.info.get("chunks_size", 1000))
        if self.version == "v3.0":
            files = sorted((self.root / "meta" / "episodes").rglob("*.parquet"))
            if not files:
                raise FileNotFoundError(f"{self.root / 'meta/episodes'}: no episodes metadata parquet")
            rows = [r for f in files for r in _read_parquet(f).to_pylist()]
        else:
            path = self.root / lf.V21_EPISODES_PATH
            if not path.exists():
                raise FileNotFoundError(f"{path}: episodes metadata is missing")
            rows = _jsonl(path)
        meta_file = self.root / ("meta/episodes" if self.version == "v3.0" else lf.V21_EPISODES_PATH)
        try:
            return self._parse_episode_rows(rows, default_emb, chunks)
        except KeyError as err:
            raise ValueError(f"{meta_file}: missing field {err.args[0]!r} in the episodes metadata") from None

    def _parse_episode_rows(self, rows: list[dict], default_emb: str | None, chunks: int) -> list[EpisodeMeta]:
        out: list[EpisodeMeta] = []
        rows.sort(key=lambda r: int(r["episode_index"]))
        for i, r in enumerate(rows):
            ep = int(r["episode_index"])
            if ep != i:
                raise ValueError(f"{self.root / 'meta'}: episode indices must be 0..N-1, found {ep} at position {i}")
            length = int(r["length"])
            if self.version == "v3.0":
                data = self.root / self.info["data_path"].format(
                    chunk_index=int(r["data/chunk_index"]), file_index=int(r["data/file_index"]))
                videos = {
                    k: (self.root / self.info["video_path"].format(
                        video_key=k, chunk_index=int(r[f"videos/{k}/chunk_index"]),
                        file_index=int(r[f"videos/{k}/file_index"])),
                        round(float(r[f"videos/{k}/from_timestamp"]) * self.fps))
                    for k in self.video_keys
                }
            else:
                data = self.root / self.info["data_path"].format(episode_chunk=ep // chunks, episode_index=ep)
                videos = {
                    k: (self.root / self.info["video_path"].format(
                        episode_chunk=ep // chunks, video_key=k, episode_index=ep), 0)
                    for k in self.video_keys
                }
            tasks = tuple(str(t) for t in (r.get("tasks") or ()))
            emb = r.get(lf.EMBODIMENT_COLUMN) or default_emb
            out.append(EpisodeMeta(ep, length, tasks, emb, data, videos))
        return out

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def numeric_features(self) -> dict[str, dict]:
        return {k: s for k, s in self.features.items() if not lf.is_video(s)}

    def task(self, episode: int) -> str:
        """The episode's instruction (its first task; else its first frame's task_index)."""
        meta = self.episodes[episode]
        if meta.tasks:
            return meta.tasks[0]
        ti = int(self.numpy_columns(episode, [lf.TASK_INDEX], validate=False)[lf.TASK_INDEX][0])
        return self.tasks[ti]

    def embodiment(self, episode: int) -> str:
        emb = self.episodes[episode].embodiment
        if emb is None:
            raise ValueError(
                f"{self.root / 'meta'}: episode {episode}: no embodiment in the episodes metadata, "
                f"info.json's {lf.TTP_INFO_KEY!r} entry, or robot_type"
            )
        return emb

    # -- data -----------------------------------------------------------------------------------
    def _episode_table(self, meta: EpisodeMeta) -> pa.Table:
        if self._table_cache is None or self._table_cache[0] != meta.data_file:
            self._table_cache = (meta.data_file, _read_parquet(meta.data_file))
        table = self._table_cache[1]
        if self.version == "v2.1":
            return table
        if lf.EPISODE_INDEX not in table.column_names:
            raise ValueError(f"{meta.data_file}: key {lf.EPISODE_INDEX}: missing column")
        eps = table.column(lf.EPISODE_INDEX).to_numpy()
        rows = np.flatnonzero(eps == meta.index)
        if rows.size and (np.diff(rows) != 1).any():
            raise ValueError(f"{meta.data_file}: episode {meta.index}: its rows are not contiguous")
        start = int(rows[0]) if rows.size else 0
        return table.slice(start, int(rows.size))

    def episode_table(self, episode: int) -> pa.Table:
        """The episode's rows of its data file: every column, unconverted (e.g. a native
        dataset's PNG image features)."""
        return self._episode_table(self.episodes[episode])

    def numpy_columns(
        self, episode: int, names: Iterable[str] | None = None, *, validate: bool = True
    ) -> dict[str, np.ndarray]:
        """The episode's numeric columns as numpy arrays.

        Args:
            episode: episode index.
            names: the features to read (default: every non-video feature).

        Keyword Args:
            validate: check shape, length, finiteness and ranges (raise ``ValueError`` naming
                file, episode, frame and key).

        Returns:
            name -> ``[T, *shape]``; features of shape ``[1]`` (LeRobot's timestamp, indices) are ``[T]``.
        """
        meta = self.episodes[episode]
        names = list(self.numeric_features) if names is None else list(names)
        table = self._episode_table(meta)
        file = str(meta.data_file)
        out: dict[str, np.ndarray] = {}
        for name in names:
            if name not in table.column_names:
                if validate:
                    raise ValueError(f"{file}: episode {episode} key {name}: missing column")
                continue
            arr = arrow_to_numpy(table.column(name), file=file, key=name)
            spec = self.features.get(name)
            if spec is not None and arr.ndim == 2 and len(lf.feature_shape(spec)) > 1:
                arr = arr.reshape(arr.shape[0], *lf.feature_shape(spec))  # [T, *shape]
            out[name] = arr
        if validate:
            specs = {n: self.features[n] for n in out if n in self.features}
            problems = lf.column_problems(out, specs, file=file, episode=episode, length=meta.length)
            if problems:
                raise ValueError("corrupt episode data:\n  " + "\n  ".join(map(str, problems)))
        return out

    def columns(
        self, episode: int, names: Iterable[str] | None = None, *, validate: bool = True
    ) -> dict[str, torch.Tensor]:
        """:meth:`numpy_columns` as torch tensors."""
        cols = self.numpy_columns(episode, names, validate=validate)
        return {k: torch.from_numpy(_writable(v)) for k, v in cols.items()}

    def frames_numpy(self, episode: int, key: str) -> np.ndarray:
        """Decoded frames of video feature ``key`` for the episode: uint8 ``[T, H, W, 3]``."""
        if key not in self.video_keys:
            raise KeyError(f"{key!r} is not a video feature of {str(self.root)!r}; video features: {self.video_keys}")
        meta = self.episodes[episode]
        path, start = meta.videos[key]
        try:
            frames = decode_frames(path, fps=self.fps, start=start, count=meta.length)
        except (FileNotFoundError, ValueError) as err:
            raise ValueError(f"{path}: episode {episode} key {key}: {err}") from err
        h, w, c = lf.feature_shape(self.features[key])
        if frames.shape[1:] != (h, w, c):
            raise ValueError(
                f"{path}: episode {episode} key {key}: frames are {list(frames.shape[1:])}, info.json says {[h, w, c]}"
            )
        return frames

    def frames(self, episode: int, key: str) -> torch.Tensor:
        """:meth:`frames_numpy` as a torch tensor."""
        return torch.from_numpy(self.frames_numpy(episode, key))

    def episode(self, episode: int) -> dict[str, object]:
        """Everything of one episode: numeric columns and decoded videos (torch), task, embodiment."""
        out: dict[str, object] = dict(self.columns(episode))
        for key in self.video_keys:
            out[key] = self.frames(episode, key)
        out["task"] = self.task(episode)
        out[lf.EMBODIMENT_COLUMN] = self.embodiment(episode)
        return out


def _writable(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    return a if a.flags.writeable else a.copy()


def _jsonl(path: Path) -> list[dict]:
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as err:
                raise ValueError(f"{path}: line {n}: not valid JSON: {err}") from err
    return rows


def open_dataset(root: str | os.PathLike) -> TactileDataset:
    """Open a LeRobot dataset folder (v3.0 or v2.1); see :class:`TactileDataset`."""
    return TactileDataset(root)
