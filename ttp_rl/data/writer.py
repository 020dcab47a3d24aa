"""Write ttp_rl datasets in the LeRobot on-disk format (v3.0; v2.1 on request).

>>> import numpy as np, tempfile
>>> from ttp_rl.data.lerobot_format import tactile_features
>>> from ttp_rl.data.writer import LeRobotWriter
>>> T = 10
>>> frames = {
...     "observation.images.ego": np.zeros((T, 64, 64, 3), np.uint8),   # HWC uint8
...     "observation.state": np.zeros((T, 200), np.float32),
...     "observation.state_mask": np.zeros((T, 200), bool),
...     "action": np.zeros((T, 200), np.float32),
...     "action_mask": np.zeros((T, 200), bool),
...     "observation.tactile.left": np.zeros((T, 351), np.float32),   # in [0, 1]
...     "observation.tactile.right": np.zeros((T, 351), np.float32),
...     "observation.tactile.available": np.ones((T, 2), bool),       # (left, right)
... }
>>> root = tempfile.mkdtemp() + "/ds"
>>> writer = LeRobotWriter(root, fps=30, features=tactile_features(cameras={"ego": (64, 64)}),
...                        embodiment="human_mano")
>>> writer.add_episode(frames, task="pick up the cup")
0
>>> writer.finalize().name
'ds'

Every array is stacked over time (``[T, *shape]``, numpy or torch). The writer checks each
episode before writing it (shapes, dtypes, finiteness, tactile in [0, 1], a known embodiment)
and raises ``ValueError`` naming the episode, frame and key. Data and video files are appended
while episodes arrive; the metadata (tasks, episodes, stats, and ``meta/info.json`` LAST) is
written by :meth:`LeRobotWriter.finalize`, each file atomically (temp file + rename). A killed
write therefore leaves a folder without ``meta/info.json``, which every reader refuses, never
a dataset that reads wrong.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.feature_stats import FeatureStats
from ttp_rl.data.video import VideoFileWriter
from ttp_rl.keys import ACTION_DIM, HAND_NAMES, NUM_TAXELS

__all__ = ["LeRobotWriter", "atomic_write_bytes", "arrow_table"]

log = logging.getLogger(__name__)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temp file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _atomic_parquet(path: Path, table: pa.Table) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    pq.write_table(table, tmp, write_page_checksum=True)  # readers verify them: garbled pages raise
    os.replace(tmp, path)


def _to_numpy(value, *, key: str, episode: int) -> np.ndarray:
    if hasattr(value, "detach"):  # torch.Tensor
        value = value.detach().cpu().numpy()
    try:
        return np.asarray(value)
    except Exception as err:  # noqa: BLE001 -- re-raised with the key named
        raise ValueError(f"episode {episode} key {key!r}: cannot convert to an array ({err})") from err


def arrow_table(columns: Mapping[str, np.ndarray], features: Mapping[str, Mapping]) -> pa.Table:
    """Per-frame columns -> an Arrow table (``[T]`` scalars; ``[T, n]`` fixed-size lists)."""
    arrays, names = [], []
    for name, arr in columns.items():
        spec = features[name]
        dtype = lf.numpy_dtype(spec)
        arr = np.ascontiguousarray(arr, dtype=dtype)
        if lf.feature_shape(spec) == (1,):
            arrays.append(pa.array(arr.reshape(-1)))
        else:
            width = int(np.prod(lf.feature_shape(spec)))
            flat = pa.array(arr.reshape(-1))
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, width))
        names.append(name)
    return pa.Table.from_arrays(arrays, names=names)


class LeRobotWriter:
    """Write episodes into a new LeRobot dataset folder.

    Args:
        root: the dataset folder to create (must be absent or empty unless ``overwrite``).

    Keyword Args:
        fps: frame rate of every stream (align multi-rate streams first, see
            :mod:`ttp_rl.data.align`).
        features: feature name -> LeRobot spec (default :func:`~ttp_rl.data.lerobot_format.tactile_features`
            ``()``, i.e. one 64x64 ``ego`` camera, state/action/masks and tactile). LeRobot's
            bookkeeping columns (timestamp, frame_index, episode_index, index, task_index) are
            added by the writer.
        embodiment: default embodiment name for :meth:`add_episode` (a name of
            :mod:`ttp_rl.spaces.embodiments`' registry).
        robot_type: LeRobot's ``robot_type`` string (default: the embodiment name).
        codebase_version: ``"v3.0"`` (default) or ``"v2.1"``.
        frames_per_file: v3.0 only: start new data/video files once a file holds this many frames.
        chunks_size: files (v3.0) or episodes (v2.1) per ``chunk-XXX`` folder.
        video_codec, pix_fmt, crf: video encoding (PyAV; libx264 / yuv420p / 18 by default).
        stats_max_rows: rows kept per feature to estimate q01/q99 (mean/std/min/max are exact).
        overwrite: delete an existing ``root`` first.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        *,
        fps: float,
        features: Mapping[str, Mapping] | None = None,
        embodiment: str | None = None,
        robot_type: str | None = None,
        codebase_version: str = lf.CODEBASE_VERSION,
        frames_per_file: int = 20_000,
        chunks_size: int = 1000,
        video_codec: str = "libx264",
        pix_fmt: str = "yuv420p",
        crf: int = 18,
        stats_max_rows: int = 100_000,
        overwrite: bool = False,
    ) -> None:
        if codebase_version not in lf.READ_VERSIONS:
            raise ValueError(f"codebase_version must be one of {lf.READ_VERSIONS}, got {codebase_version!r}")
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        self.root = Path(root)
        if self.root.exists() and any(self.root.iterdir()):
            if not overwrite:
                raise FileExistsError(
                    f"dataset folder {str(self.root)!r} is not empty; pass overwrite=True to replace it"
                )
            shutil.rmtree(self.root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.fps = float(fps)
        self.features = {k: dict(v) for k, v in (features or lf.tactile_features()).items()}
        for name in self.features:
            if name in lf.DEFAULT_FEATURES:
                raise ValueError(f"feature {name!r} is LeRobot's own column; the writer adds it")
        if embodiment is not None:
            _check_embodiment(embodiment, episode=None)
        self.embodiment = embodiment
        self.robot_type = robot_type or embodiment
        self.version = codebase_version
        self.frames_per_file = int(frames_per_file)
        self.chunks_size = int(chunks_size)
        self.video_opts = {"codec": video_codec, "pix_fmt": pix_fmt, "crf": crf}
        self.video_keys = [k for k, s in self.features.items() if lf.is_video(s)]
        self.all_features = {**self.features, **lf.DEFAULT_FEATURES}
        self._stats = {
            k: FeatureStats(max_rows=stats_max_rows)
            for k, s in self.all_features.items()
            if lf.is_video(s) or lf.numpy_dtype(s).kind in "fiu"
        }
        self._tasks: dict[str, int] = {}
        self._episodes: list[dict] = []
        self._episode_stats: list[dict] = []
        self._total = 0
        self._file_counter = 0  # v3.0: index of the current data/video file
        self._file_frames = 0  # frames in the current file
        self._pq: pq.ParquetWriter | None = None
        self._videos: dict[str, VideoFileWriter] = {}
        self._finalized = False

    # -- episodes -------------------------------------------------------------------------------
    def add_episode(
        self,
        frames: Mapping[str, object],
        task: str,
        embodiment: str | None = None,
    ) -> int:
        """Check and write one episode.

        Args:
            frames: feature name -> array ``[T, *shape]`` for every feature of the dataset (videos
                ``[T, H, W, 3]`` uint8).
            task: the episode's language instruction.
            embodiment: registry name (default: the writer's ``embodiment``).

        Timestamps are ``frame_index / fps`` (LeRobot locates video frames by them): resample
        multi-rate streams onto one timeline first (:func:`ttp_rl.data.align.align_streams`).

        Returns:
            The episode index.
        """
        if self._finalized:
            raise RuntimeError(f"dataset {str(self.root)!r} is finalized; open a new writer")
        ep = len(self._episodes)
        embodiment = embodiment or self.embodiment
        if embodiment is None:
            raise ValueError(f"episode {ep}: no embodiment given (and the writer has no default)")
        _check_embodiment(embodiment, episode=ep)
        if not isinstance(task, str) or not task:
            raise ValueError(f"episode {ep}: task must be a non-empty string, got {task!r}")
        unknown = sorted(set(frames) - set(self.features))
        if unknown:
            raise ValueError(f"episode {ep}: unknown feature(s) {unknown}; dataset features: {sorted(self.features)}")
        missing = sorted(set(self.features) - set(frames))
        if missing:
            raise ValueError(f"episode {ep}: missing feature(s) {missing}")
        arrays = {k: _to_numpy(v, key=k, episode=ep) for k, v in frames.items()}
        lengths = {k: (a.shape[0] if a.ndim else 0) for k, a in arrays.items()}
        T = max(lengths.values())
        if T == 0 or len(set(lengths.values())) != 1:
            raise ValueError(f"episode {ep}: features must share one length T >= 1, got {lengths}")
        numeric = {k: a for k, a in arrays.items() if not lf.is_video(self.features[k])}
        problems = lf.column_problems(
            numeric, {k: self.features[k] for k in numeric}, file="<add_episode input>",
            episode=ep, length=T,
        )
        for key in self.video_keys:
            h, w, c = lf.feature_shape(self.features[key])
            a = arrays[key]
            if a.shape[1:] != (h, w, c) or a.dtype != np.uint8:
                problems.append(lf.Problem("<add_episode input>", f"expected uint8 [T, {h}, {w}, {c}], got {a.dtype} {list(a.shape)}", ep, None, key))
        if problems:
            raise ValueError("invalid episode:\n  " + "\n  ".join(map(str, problems)))
        ts = np.arange(T, dtype=np.float64) / self.fps
        task_index = self._tasks.setdefault(task, len(self._tasks))
        columns = {k: numeric[k] for k in self.features if k in numeric}
        columns[lf.TIMESTAMP] = ts.astype(np.float32)
        columns[lf.FRAME_INDEX] = np.arange(T, dtype=np.int64)
        columns[lf.EPISODE_INDEX] = np.full(T, ep, np.int64)
        columns[lf.INDEX] = np.arange(self._total, self._total + T, dtype=np.int64)
        columns[lf.TASK_INDEX] = np.full(T, task_index, np.int64)
        row: dict = {lf.EPISODE_INDEX: ep, "tasks": [task], "length": T, lf.EMBODIMENT_COLUMN: embodiment}
        self._write_data(ep, columns, row)
        self._write_videos(ep, arrays, row)
        self._update_stats(columns, arrays)
        self._episodes.append(row)
        self._total += T
        if self.version != "v2.1":
            self._file_frames += T
            if self._file_frames >= self.frames_per_file:
                self._close_files()
                self._file_counter += 1
                self._file_frames = 0
        return ep

    def _chunk_file(self) -> dict[str, int]:
        return {"chunk_index": self._file_counter // self.chunks_size, "file_index": self._file_counter % self.chunks_size}

    def _write_data(self, ep: int, columns: dict[str, np.ndarray], row: dict) -> None:
        table = arrow_table(columns, self.all_features)
        if self.version == "v2.1":
            path = self.root / lf.V21_DATA_PATH.format(episode_chunk=ep // self.chunks_size, episode_index=ep)
            _atomic_parquet(path, table)
            return
        cf = self._chunk_file()
        if self._pq is None:
            path = self.root / lf.V3_DATA_PATH.format(**cf)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._pq = pq.ParquetWriter(path, table.schema, write_page_checksum=True)
        self._pq.write_table(table)
        row["data/chunk_index"], row["data/file_index"] = cf["chunk_index"], cf["file_index"]
        row["dataset_from_index"], row["dataset_to_index"] = self._total, self._total + len(table)

    def _write_videos(self, ep: int, arrays: dict[str, np.ndarray], row: dict) -> None:
        for key in self.video_keys:
            frames = arrays[key]
            h, w, _ = lf.feature_shape(self.features[key])
            if self.version == "v2.1":
                path = self.root / lf.V21_VIDEO_PATH.format(episode_chunk=ep // self.chunks_size, video_key=key, episode_index=ep)
                with VideoFileWriter(path, fps=self.fps, height=h, width=w, **self.video_opts) as vw:
                    vw.write(frames)
                continue
            cf = self._chunk_file()
            if key not in self._videos:
                path = self.root / lf.V3_VIDEO_PATH.format(video_key=key, **cf)
                self._videos[key] = VideoFileWriter(path, fps=self.fps, height=h, width=w, **self.video_opts)
            vw = self._videos[key]
            start = vw.num_frames
            vw.write(frames)
            row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"] = cf["chunk_index"], cf["file_index"]
            row[f"videos/{key}/from_timestamp"] = start / self.fps
            row[f"videos/{key}/to_timestamp"] = (start + len(frames)) / self.fps

    def _update_stats(self, columns: dict[str, np.ndarray], arrays: dict[str, np.ndarray]) -> None:
        ep_stats = {}
        for key, acc in self._stats.items():
            if lf.is_video(self.all_features[key]):
                frames = arrays[key]  # [T, H, W, 3]
                step = max(1, int(np.sqrt(frames.shape[1] * frames.shape[2] / 256)))
                rows = frames[:, ::step, ::step].reshape(-1, 3) / 255.0  # [n_pix, 3]
            else:
                rows = columns[key].reshape(len(columns[key]), -1)
            acc.update(rows)
            r = rows.astype(np.float64)
            ep_stats[key] = {"mean": r.mean(0).tolist(), "std": r.std(0).tolist(), "min": r.min(0).tolist(),
                             "max": r.max(0).tolist(), "count": [len(r)]}
        self._episode_stats.append(ep_stats)

    def _close_files(self) -> None:
        if self._pq is not None:
            self._pq.close()
            self._pq = None
        for vw in self._videos.values():
            vw.close()
        self._videos = {}

    # -- metadata -------------------------------------------------------------------------------
    def finalize(self) -> Path:
        """Close the files and write tasks, episodes, stats and (last) ``meta/info.json``."""
        if self._finalized:
            return self.root
        self._close_files()
        if not self._episodes:
            raise ValueError(f"dataset {str(self.root)!r}: no episode was added")
        tasks = sorted(self._tasks, key=self._tasks.get)
        if self.version == "v2.1":
            self._write_jsonl(lf.V21_TASKS_PATH, [{"task_index": i, "task": t} for i, t in enumerate(tasks)])
            self._write_jsonl(lf.V21_EPISODES_PATH, self._episodes)
            self._write_jsonl(lf.V21_EPISODES_STATS_PATH, [
                {"episode_index": i, "stats": s} for i, s in enumerate(self._episode_stats)])
        else:
            _atomic_parquet(self.root / lf.V3_TASKS_PATH, _tasks_table(tasks))
            rows = [{**r, "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0} for r in self._episodes]
            _atomic_parquet(self.root / lf.V3_EPISODES_PATH.format(chunk_index=0, file_index=0), pa.Table.from_pylist(rows))
        stats = {}
        for key, acc in self._stats.items():
            s = acc.as_dict()
            if lf.is_video(self.all_features[key]):  # LeRobot's per-channel [3, 1, 1] layout
                s = {k: [[[v]] for v in vals] if k != "count" else vals for k, vals in s.items()}
            stats[key] = s
        atomic_write_bytes(self.root / lf.STATS_PATH, json.dumps(stats).encode())
        atomic_write_bytes(self.root / lf.INFO_PATH, json.dumps(self._info(len(tasks)), indent=2).encode())
        self._finalized = True
        log.info("wrote %d episodes (%d frames) to %s", len(self._episodes), self._total, self.root)
        return self.root

    def _write_jsonl(self, rel: str, rows: list[dict]) -> None:
        atomic_write_bytes(self.root / rel, "".join(json.dumps(r) + "\n" for r in rows).encode())

    def _info(self, num_tasks: int) -> dict:
        features = {}
        for key, spec in self.all_features.items():
            spec = dict(spec)
            if lf.is_video(spec):
                h, w, c = lf.feature_shape(spec)
                spec["info"] = {
                    "video.height": h, "video.width": w, "video.channels": c,
                    "video.codec": self.video_opts["codec"], "video.pix_fmt": self.video_opts["pix_fmt"],
                    "video.fps": self.fps, "video.is_depth_map": False, "has_audio": False,
                }
            features[key] = spec
        v21 = self.version == "v2.1"
        n_eps = len(self._episodes)
        info = {
            "codebase_version": self.version,
            "robot_type": self.robot_type,
            "total_episodes": n_eps,
            "total_frames": self._total,
            "total_tasks": num_tasks,
            "chunks_size": self.chunks_size,
            "fps": self.fps,
            "splits": {"train": f"0:{n_eps}"},
            "data_path": lf.V21_DATA_PATH if v21 else lf.V3_DATA_PATH,
            "video_path": (lf.V21_VIDEO_PATH if v21 else lf.V3_VIDEO_PATH) if self.video_keys else None,
            "features": features,
        }
        if v21:
            info["total_chunks"] = (n_eps - 1) // self.chunks_size + 1
            info["total_videos"] = n_eps * len(self.video_keys)
        else:
            info["data_files_size_in_mb"] = 100
            info["video_files_size_in_mb"] = 500
        videos = sorted((self.root / "videos").rglob("*.mp4")) if self.video_keys else []
        info[lf.TTP_INFO_KEY] = {
            "format_version": 1,
            "embodiments": sorted({r[lf.EMBODIMENT_COLUMN] for r in self._episodes}),
            "hands": list(HAND_NAMES),
            "num_taxels": NUM_TAXELS,
            "action_dim": ACTION_DIM,
            # mp4 has no checksums (a flipped bit can decode to plausible wrong frames): readers
            # compare these (parquet files carry page checksums instead)
            lf.VIDEO_SHA256_KEY: {p.relative_to(self.root).as_posix(): lf.file_sha256(p) for p in videos},
        }
        return info

    def __enter__(self) -> LeRobotWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finalize()
        else:  # leave no info.json: the folder stays unreadable rather than wrong
            self._close_files()


def _tasks_table(tasks: list[str]) -> pa.Table:
    """LeRobot v3's tasks.parquet: a pandas frame indexed by the task string, column task_index."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _check_embodiment(name: str, *, episode: int | None) -> None:
    from ttp_rl.spaces.embodiments import get_embodiment

    try:
        get_embodiment(name)
    except KeyError as err:
        where = f"episode {episode}: " if episode is not None else ""
        raise ValueError(f"{where}{err.args[0]}") from None
