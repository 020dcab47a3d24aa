"""Read LeRobot datasets (v3.0 and v2.1) episode by episode: numeric columns, video frames, tasks.

:func:`open_dataset` parses the metadata only (cheap) and checks it (:mod:`ttp_rl.data.metadata`:
field types, lengths against spans and video times, overlapping video frames, info.json's totals);
columns and frames are read on demand and checked against the schema and the metadata (shape,
length, dtype, finiteness, tactile range, bookkeeping columns, undeclared columns, video frame
count and size, decoder errors). Bad data raises :class:`~ttp_rl.data.lerobot_format.DatasetError`
(a ``ValueError``; :class:`~ttp_rl.data.lerobot_format.MissingFileError`, also a
``FileNotFoundError``, for a missing file) with a one-line message naming the file, episode,
frame and key and what was expected; it never returns silently.

torchrl's own reader (:class:`torchrl.data.datasets.LeRobotExperienceReplay`) reads these folders
too (tested), but only through a Hugging Face hub snapshot and the ``datasets`` package, and as a
flat replay buffer without ttp_rl's features checked; this reader works on any local folder with
pyarrow and PyAV alone, per episode.

The per-episode embodiment is ttp_rl's ``embodiment`` column of the episodes metadata; for a
dataset written elsewhere it falls back to the single embodiment of info.json's ``ttp_rl``
entry, else to ``robot_type``; :meth:`TactileDataset.embodiment` checks the name against the
registry of :mod:`ttp_rl.spaces.embodiments`.

>>> from ttp_rl.data.reader import open_dataset
>>> ds = open_dataset("path/to/dataset")                       # doctest: +SKIP
>>> cols = ds.columns(0)            # {"observation.state": float32 [T, 200], ...}  # doctest: +SKIP
>>> ego = ds.frames(0, "observation.images.ego")               # uint8 [T, H, W, 3]  # doctest: +SKIP
>>> ds.task(0), ds.embodiment(0)                                # doctest: +SKIP
('pick up the cup', 'human_mano')
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data import metadata as md
from ttp_rl.data.lerobot_format import DatasetError, MissingFileError, Problem
from ttp_rl.data.metadata import EpisodeMeta
from ttp_rl.data.video import count_frames, decode_frames, has_frame

__all__ = ["EpisodeMeta", "TactileDataset", "open_dataset", "arrow_to_numpy"]


def arrow_to_numpy(column: pa.ChunkedArray | pa.Array, *, file: str, key: str,
                   episode: int | None = None) -> np.ndarray:
    """An Arrow column -> numpy: scalars ``[T]``, (fixed-size or uniform) lists ``[T, n]``.

    Null rows and rows of a list length other than the rest raise a
    :class:`~ttp_rl.data.lerobot_format.DatasetError` naming the file, episode, frame and key.
    """
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    n = len(arr)
    if arr.null_count:
        frame = int(np.flatnonzero(arr.is_null().to_numpy(zero_copy_only=False))[0])
        raise DatasetError(Problem(file, f"{arr.null_count} null row(s); expected a value in every frame",
                                   episode, frame, key))
    if pa.types.is_fixed_size_list(arr.type) or pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        if pa.types.is_fixed_size_list(arr.type):
            width = arr.type.list_size
        else:
            lengths = arr.value_lengths().to_numpy(zero_copy_only=False)
            width = int(np.bincount(lengths).argmax()) if n else 0
            if n and (lengths != width).any():
                bad = int(np.flatnonzero(lengths != width)[0])
                raise DatasetError(Problem(file, f"list of length {int(lengths[bad])}, expected {width} like "
                                           "the other rows", episode, bad, key))
        flat = arr.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(n, width)  # [T, n]
    return arr.to_numpy(zero_copy_only=False)


class TactileDataset:
    """A LeRobot dataset on disk (v3.0 or v2.1), read per episode.

    Args:
        root: the dataset folder (holding ``meta/info.json``).

    Keyword Args:
        strict: raise a :class:`~ttp_rl.data.lerobot_format.DatasetError` at open for the
            metadata's inconsistencies (:attr:`metadata_problems`); ``False`` (the dataset check)
            opens past them. Metadata that cannot be used at all raises either way.

    Attributes:
        root, info (the parsed info.json), version, fps, features (name -> spec, including
        LeRobot's bookkeeping columns), video_keys, tasks (task_index -> string),
        episodes (list of :class:`EpisodeMeta`, by episode index), num_frames,
        metadata_problems (inconsistent lengths, spans, video times and totals).
    """

    def __init__(self, root: str | os.PathLike, *, strict: bool = True) -> None:
        self.root = Path(root)
        self.info = md.load_info(self.root)
        self._register_embodiments()  # before the episodes' embodiments are looked up
        self.version = str(self.info["codebase_version"])
        self.fps = float(self.info["fps"])
        self.features: dict[str, dict] = dict(self.info["features"])
        self.video_keys = [k for k, s in self.features.items() if lf.is_video(s)]
        self.tasks = md.load_tasks(self.root, self.version)
        self.episodes, self.metadata_problems = md.load_episodes(
            self.root, self.info, default_embodiment=self._default_embodiment())
        self.num_frames = sum(e.length for e in self.episodes)
        self.metadata_problems += md.total_problems(
            self.info, self.root / lf.INFO_PATH, episodes=len(self.episodes), frames=self.num_frames,
            tasks=len(self.tasks))
        if strict and self.metadata_problems:
            raise DatasetError(self.metadata_problems)
        self._offsets = np.cumsum([0] + [e.length for e in self.episodes]).tolist()
        self._last_in_file: dict[tuple[str, Path], int] = {}  # the episode ending each video file
        for e in self.episodes:
            for key, (path, start) in e.videos.items():
                last = self._last_in_file.get((key, path))
                if last is None or self.episodes[last].videos[key][1] < start:
                    self._last_in_file[(key, path)] = e.index
        self._table_cache: tuple[Path, pa.Table] | None = None
        self._sha256 = self.info.get(lf.TTP_INFO_KEY, {}).get(lf.VIDEO_SHA256_KEY, {})
        self._verified: set[Path] = set()

    def _register_embodiments(self) -> None:
        """Register the embodiment files the dataset carries (``meta/embodiments/*.yaml``,
        written by the importer for an embodiment that is not built in)."""
        folder = self.root / "meta" / "embodiments"
        if folder.is_dir():
            from ttp_rl.spaces.embodiments import load_embodiment

            for path in sorted(folder.glob("*.yaml")):
                load_embodiment(path)

    # -- metadata -------------------------------------------------------------------------------
    def _default_embodiment(self) -> str | None:
        entry = self.info.get(lf.TTP_INFO_KEY)
        names = entry.get("embodiments", []) if isinstance(entry, dict) else []
        if isinstance(names, list) and len(names) == 1:
            return str(names[0])
        robot = self.info.get("robot_type")
        return None if robot is None else str(robot)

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
        if ti not in self.tasks:
            raise DatasetError(Problem(str(meta.data_file), f"task_index {ti} is not in the tasks table "
                                       f"(expected one of {sorted(self.tasks)})", episode, 0, lf.TASK_INDEX))
        return self.tasks[ti]

    def embodiment(self, episode: int) -> str:
        """The episode's embodiment, a name of :mod:`ttp_rl.spaces.embodiments`' registry."""
        from ttp_rl.spaces.embodiments import get_embodiment

        meta = self.episodes[episode]
        where = str(meta.meta_file or self.root / "meta")
        if meta.embodiment is None:
            raise DatasetError(Problem(where, "no embodiment in the episodes metadata, info.json's "
                                       f"{lf.TTP_INFO_KEY!r} entry, or robot_type", episode, None,
                                       lf.EMBODIMENT_COLUMN))
        try:
            get_embodiment(meta.embodiment)
        except KeyError as err:
            raise DatasetError(Problem(where, err.args[0], episode, None, lf.EMBODIMENT_COLUMN)) from None
        return meta.embodiment

    # -- data -----------------------------------------------------------------------------------
    def _episode_table(self, meta: EpisodeMeta) -> pa.Table:
        if self._table_cache is None or self._table_cache[0] != meta.data_file:
            self._table_cache = (meta.data_file, md.read_parquet(meta.data_file, episode=meta.index))
        table = self._table_cache[1]
        if self.version == "v2.1":
            return table
        if lf.EPISODE_INDEX not in table.column_names:
            raise DatasetError(Problem(str(meta.data_file), "missing column", meta.index, None, lf.EPISODE_INDEX))
        eps = arrow_to_numpy(table.column(lf.EPISODE_INDEX), file=str(meta.data_file), key=lf.EPISODE_INDEX)
        rows = np.flatnonzero(eps == meta.index)
        if rows.size and (np.diff(rows) != 1).any():
            gap = int(np.flatnonzero(np.diff(rows) != 1)[0]) + 1
            raise DatasetError(Problem(str(meta.data_file), "the episode's rows are not contiguous: expected "
                                       f"row {int(rows[0]) + gap} next, found row {int(rows[gap])}",
                                       meta.index, gap, lf.EPISODE_INDEX))
        start = int(rows[0]) if rows.size else 0
        return table.slice(start, int(rows.size))

    def episode_table(self, episode: int) -> pa.Table:
        """The episode's rows of its data file: every column, unconverted (e.g. a native
        dataset's PNG image features)."""
        return self._episode_table(self.episodes[episode])

    def row_count_problems(self) -> list[Problem]:
        """Episodes whose length disagrees with the rows their data file holds of them.

        Reads only each data file's ``episode_index`` column (v3.0) or footer (v2.1): cheap next
        to reading the data, and what the frame cache checks before it sizes its arrays by the
        metadata's lengths. A missing or unreadable file is a problem of each of its episodes.
        """
        out = []
        by_file: dict[Path, list[EpisodeMeta]] = {}
        for e in self.episodes:
            by_file.setdefault(e.data_file, []).append(e)
        for path, eps in by_file.items():
            try:
                if self.version == "v2.1":
                    counts = {eps[0].index: md.read_parquet(path, episode=eps[0].index, columns=[]).num_rows}
                else:
                    table = md.read_parquet(path, episode=eps[0].index, columns=[lf.EPISODE_INDEX])
                    ids = arrow_to_numpy(table.column(0), file=str(path), key=lf.EPISODE_INDEX)
                    values, n = np.unique(ids, return_counts=True)
                    counts = dict(zip(values.tolist(), n.tolist()))
            except DatasetError as err:  # every episode of the file is unreadable
                first = err.problems[0]
                out += [Problem(first.file, first.message, e.index, first.frame, first.key) for e in eps]
                continue
            for e in eps:
                if counts.get(e.index, 0) != e.length:
                    out.append(Problem(str(path), f"the metadata says {e.length} frames, the data file holds "
                                       f"{counts.get(e.index, 0)} rows of the episode", e.index))
        return out

    def episode_problems(
        self, episode: int, columns: dict[str, np.ndarray], names: Iterable[str] | None = None
    ) -> list[Problem]:
        """What is wrong with an episode's columns (read with ``validate=False``): every declared
        feature of ``names`` (default: all numeric ones) present with its shape, length, dtype,
        finite values and range; bookkeeping columns agreeing with the metadata; no column of
        the data file left undeclared in info.json."""
        meta = self.episodes[episode]
        file = str(meta.data_file)
        names = list(self.numeric_features) if names is None else list(names)
        table = self._episode_table(meta)
        out = [Problem(file, "column is not declared in info.json's features (expected none besides "
                       "them)", episode, None, c)
               for c in table.column_names if c not in self.features and not c.startswith("__")]
        out += [Problem(file, "missing column", episode, None, n) for n in names if n not in table.column_names]
        specs = {n: self.features[n] for n in names if n in columns and n in self.features}
        out += lf.column_problems(columns, specs, file=file, episode=episode, length=meta.length)
        out += md.bookkeeping_problems(columns, file=file, episode=episode, length=meta.length,
                                       offset=self._offsets[episode], fps=self.fps, tasks=self.tasks)
        return out

    def numpy_columns(
        self, episode: int, names: Iterable[str] | None = None, *, validate: bool = True
    ) -> dict[str, np.ndarray]:
        """The episode's numeric columns as numpy arrays.

        Args:
            episode: episode index.
            names: the features to read (default: every non-video feature).

        Keyword Args:
            validate: check them (:meth:`episode_problems`) and raise a
                :class:`~ttp_rl.data.lerobot_format.DatasetError` (a ``ValueError``) whose one-line
                message names the file, episode, frame and key of the first problem.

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
                continue
            arr = arrow_to_numpy(table.column(name), file=file, key=name, episode=episode)
            spec = self.features.get(name)
            shape = lf.feature_shape(spec) if spec is not None else ()
            if arr.ndim == 2 and len(shape) > 1 and arr.shape[1] == int(np.prod(shape)):
                arr = arr.reshape(arr.shape[0], *shape)  # [T, *shape]
            out[name] = arr
        if validate:
            problems = self.episode_problems(episode, out, names)
            if problems:
                raise DatasetError(problems)
        return out

    def columns(
        self, episode: int, names: Iterable[str] | None = None, *, validate: bool = True
    ) -> dict[str, torch.Tensor]:
        """:meth:`numpy_columns` as torch tensors."""
        cols = self.numpy_columns(episode, names, validate=validate)
        return {k: torch.from_numpy(_writable(v)) for k, v in cols.items()}

    def frames_numpy(self, episode: int, key: str) -> np.ndarray:
        """Decoded frames of video feature ``key`` for the episode: uint8 ``[T, H, W, 3]``.

        Bad video raises a :class:`~ttp_rl.data.lerobot_format.DatasetError` naming the file,
        episode and key: missing, unreadable or corrupt, short, the wrong frame size, or (for
        the episode the file ends with) frames no episode uses after the episode's last one.
        """
        if key not in self.video_keys:
            raise KeyError(f"{key!r} is not a video feature of {str(self.root)!r}; video features: {self.video_keys}")
        meta = self.episodes[episode]
        path, start = meta.videos[key]
        try:
            frames = decode_frames(path, fps=self.fps, start=start, count=meta.length)
            longer = self._last_in_file.get((key, path)) == episode and has_frame(
                path, fps=self.fps, index=start + meta.length)
        except FileNotFoundError:
            raise MissingFileError(Problem(str(path), "video file is missing", episode, None, key)) from None
        except ValueError as err:
            text = str(err).removeprefix(f"video {os.fspath(path)!r}: ")
            raise DatasetError(Problem(str(path), text, episode, None, key)) from err
        if longer:
            raise DatasetError(Problem(str(path), f"the file holds frames after frame {start + meta.length - 1}, "
                                       f"expected it to end with the episode's last frame (the metadata's "
                                       f"episodes use frames 0..{start + meta.length - 1})", episode,
                                       meta.length, key))
        h, w, c = lf.feature_shape(self.features[key])
        if frames.shape[1:] != (h, w, c):
            raise DatasetError(Problem(str(path), f"frames are {list(frames.shape[1:])}, info.json says "
                                       f"{[h, w, c]}", episode, None, key))
        bad = self.video_checksum_problem(path, episode=episode, key=key)
        if bad is not None:
            raise DatasetError(bad)
        return frames

    def video_checksum_problem(self, path: Path, *, episode: int | None, key: str) -> Problem | None:
        """A problem when the video file's sha256 differs from the one the writer recorded in
        info.json (once per file and dataset object; None for files without a record)."""
        want = self._sha256.get(path.relative_to(self.root).as_posix())
        if want is None or path in self._verified:
            return None
        got = lf.file_sha256(path)
        if got != want:
            uses = {e.index: e.videos[key][1] + e.length for e in self.episodes if e.videos.get(key, (None,))[0] == path}
            try:
                n = count_frames(path)
            except ValueError:
                n = None
            frames = (f"; it holds {n} frames, episodes {sorted(uses)} use {max(uses.values())}"
                      if n is not None and uses and n != max(uses.values()) else "")
            return Problem(str(path), f"sha256 {got[:16]}..., expected {want[:16]}... as info.json's "
                           f"{lf.TTP_INFO_KEY!r} entry records (the file changed after it was written{frames})",
                           episode, None, key)
        self._verified.add(path)
        return None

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


def open_dataset(root: str | os.PathLike, *, strict: bool = True) -> TactileDataset:
    """Open a LeRobot dataset folder (v3.0 or v2.1); see :class:`TactileDataset`."""
    return TactileDataset(root, strict=strict)
