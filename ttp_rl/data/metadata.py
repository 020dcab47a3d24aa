"""A LeRobot dataset's metadata (info.json, tasks, episodes), parsed and cross-checked for the reader.

:func:`load_info`, :func:`load_tasks` and :func:`load_episodes` raise
:class:`~ttp_rl.data.lerobot_format.DatasetError` (:class:`~ttp_rl.data.lerobot_format.MissingFileError`
for a missing file) naming the file, episode and key when the metadata cannot be used at all: not
JSON, a missing field, a value of the wrong type (a non-positive fps, a shape that is not a list
of positive integers, a NaN video time, a path template with unknown fields). The inconsistencies
a reader can read past -- a length below 1, an episode whose length disagrees with its
``dataset_from_index..dataset_to_index`` span or its video times, two episodes claiming the same
video frames, info.json totals that disagree with the episodes -- are returned as
:class:`~ttp_rl.data.lerobot_format.Problem` lists: :class:`~ttp_rl.data.reader.TactileDataset`
raises them, ``python -m ttp_rl.data.check`` lists them. :func:`bookkeeping_problems` checks an
episode's LeRobot bookkeeping columns against the metadata.
"""

from __future__ import annotations

import json
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.lerobot_format import DatasetError, MissingFileError, Problem

__all__ = ["EpisodeMeta", "TIMESTAMP_TOLERANCE_S", "read_parquet", "read_jsonl", "load_info",
           "load_tasks", "load_episodes", "total_problems", "bookkeeping_problems"]

#: Timestamps must be ``frame_index / fps`` within this (LeRobot's tolerance), plus float32 rounding.
TIMESTAMP_TOLERANCE_S = 1e-4
#: The fields each path template of info.json is formatted with, per version.
_TEMPLATE_FIELDS = {
    "v3.0": {"chunk_index": 0, "file_index": 0, "video_key": "k"},
    "v2.1": {"episode_chunk": 0, "episode_index": 0, "video_key": "k"},
}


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
        meta_file: the episodes metadata file describing it.
    """

    index: int
    length: int
    tasks: tuple[str, ...]
    embodiment: str | None
    data_file: Path
    videos: dict[str, tuple[Path, int]] = field(default_factory=dict)
    meta_file: Path | None = None


def read_parquet(path: Path, *, what: str = "data file", episode: int | None = None,
                 columns: list[str] | None = None) -> pa.Table:
    """A parquet file (page checksums verified where it has them), or a DatasetError naming it."""
    if not path.exists():
        raise MissingFileError(Problem(str(path), f"{what} is missing", episode))
    try:
        return pq.read_table(path, columns=columns, page_checksum_verification=True)
    except (pa.ArrowException, OSError) as err:
        raise DatasetError(Problem(str(path), f"unreadable parquet file (truncated or corrupt?): {err}",
                                   episode)) from err


def read_jsonl(path: Path, *, what: str) -> list[dict]:
    if not path.exists():
        raise MissingFileError(Problem(str(path), f"{what} is missing"))
    rows = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        if line.strip():
            try:
                row = json.loads(line)
            except json.JSONDecodeError as err:
                raise DatasetError(Problem(str(path), f"line {n}: not valid JSON: {err}")) from err
            if not isinstance(row, dict):
                raise DatasetError(Problem(str(path), f"line {n}: expected a JSON object, got {line.strip()[:40]!r}"))
            rows.append(row)
    return rows


def load_info(root: Path) -> dict:
    """``meta/info.json``, checked: version, fps, feature specs, path templates, chunks_size."""
    path = root / lf.INFO_PATH
    if not path.exists():
        raise MissingFileError(Problem(str(path), f"missing; {str(root)!r} is not a finalized LeRobot dataset "
                                       "(a writer that did not call finalize() leaves no info.json)"))
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(Problem(str(path), f"not valid JSON: {err}")) from err

    def bad(message: str, key: str | None = None) -> DatasetError:
        return DatasetError(Problem(str(path), message, key=key))

    if not isinstance(info, dict):
        raise bad(f"expected a JSON object, got {type(info).__name__}")
    version = str(info.get("codebase_version", ""))
    if version not in lf.READ_VERSIONS:
        raise bad(f"codebase_version {version!r} is not supported; expected one of {lf.READ_VERSIONS}",
                  "codebase_version")
    for name in ("fps", "features", "data_path"):
        if name not in info:
            raise bad(f"missing field {name!r}", name)
    fps = info["fps"]
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps) or fps <= 0:
        raise bad(f"fps must be a finite number > 0, got {fps!r}", "fps")
    features = info["features"]
    if not isinstance(features, dict):
        raise bad(f"features must map feature names to specs, got {type(features).__name__}", "features")
    for name, spec in features.items():
        shape = spec.get("shape") if isinstance(spec, dict) else None
        if not isinstance(spec, dict) or not isinstance(spec.get("dtype"), str):
            raise bad(f"expected a feature spec {{'dtype': str, 'shape': [...]}}, got {spec!r}", name)
        if not isinstance(shape, list | tuple) or not shape or not all(
                isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in shape):
            raise bad(f"shape must be a list of integers >= 1, got {shape!r}", name)
        if lf.is_video(spec) and (len(shape) != 3 or shape[2] != 3):
            raise bad(f"video shape must be [H, W, 3], got {list(shape)}", name)
    chunks = info.get("chunks_size", 1000)
    if isinstance(chunks, bool) or not isinstance(chunks, int) or chunks < 1:
        raise bad(f"chunks_size must be an integer >= 1, got {chunks!r}", "chunks_size")
    entry = info.get(lf.TTP_INFO_KEY, {})
    sums = entry.get(lf.VIDEO_SHA256_KEY, {}) if isinstance(entry, dict) else None
    if not isinstance(sums, dict) or not all(isinstance(v, str) for v in sums.values()):
        raise bad(f"expected {{{lf.VIDEO_SHA256_KEY!r}: {{video file: sha256}}, ...}}, got {entry!r:.80}",
                  lf.TTP_INFO_KEY)
    videos = any(lf.is_video(s) for s in features.values())
    for name in ("data_path", "video_path") if videos else ("data_path",):
        template = info.get(name)
        try:
            str(template).format(**_TEMPLATE_FIELDS[version])
            ok = isinstance(template, str)
        except (KeyError, IndexError, ValueError, AttributeError):
            ok = False
        if not ok:
            raise bad(f"{template!r} is not a {version} path template: expected fields from "
                      f"{sorted(_TEMPLATE_FIELDS[version])}", name)
    return info


def load_tasks(root: Path, version: str) -> dict[int, str]:
    """task_index -> task string."""
    if version == "v3.0":
        path = root / lf.V3_TASKS_PATH
        table = read_parquet(path, what="tasks file")
        key = "task" if "task" in table.column_names else "__index_level_0__"
        rows = table.to_pylist()
    else:
        path = root / lf.V21_TASKS_PATH
        rows, key = read_jsonl(path, what="tasks file"), "task"
    out = {}
    for n, r in enumerate(rows):
        for name in ("task_index", key):
            if name not in r:
                raise DatasetError(Problem(str(path), f"row {n}: missing field {name!r}", key=name))
        out[_as_int(r["task_index"], file=path, episode=None, key="task_index")] = str(r[key])
    return out


def _as_int(value, *, file: Path, episode: int | None, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if not (isinstance(value, float) and value.is_integer()):
            raise DatasetError(Problem(str(file), f"expected an integer, got {value!r}", episode, None, key))
    return int(value)


def _field(row: Mapping, key: str, *, file: Path, episode: int | None):
    if key not in row:
        raise DatasetError(Problem(str(file), "missing field in the episodes metadata", episode, None, key))
    return row[key]


def _time(row: Mapping, key: str, *, file: Path, episode: int) -> float:
    value = _field(row, key, file=file, episode=episode)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise DatasetError(Problem(str(file), f"expected a finite time >= 0 (seconds), got {value!r}",
                                   episode, None, key))
    return float(value)


def load_episodes(root: Path, info: dict, *, default_embodiment: str | None) -> tuple[list[EpisodeMeta], list[Problem]]:
    """The episodes metadata, and its inconsistencies (lengths, spans, video times, overlaps)."""
    version, fps = info["codebase_version"], float(info["fps"])
    video_keys = [k for k, s in info["features"].items() if lf.is_video(s)]
    if version == "v3.0":
        files = sorted((root / "meta" / "episodes").rglob("*.parquet"))
        if not files:
            raise MissingFileError(Problem(str(root / "meta/episodes"), "no episodes metadata parquet"))
        rows = [(f, r) for f in files for r in read_parquet(f, what="episodes metadata file").to_pylist()]
    else:
        path = root / lf.V21_EPISODES_PATH
        rows = [(path, r) for r in read_jsonl(path, what="episodes metadata")]
    parsed = sorted(((_as_int(_field(r, lf.EPISODE_INDEX, file=f, episode=None), file=f, episode=None,
                               key=lf.EPISODE_INDEX), f, r) for f, r in rows), key=lambda x: x[0])
    out, problems, offset = [], [], 0
    spans: dict[tuple[str, Path], list[tuple[int, int, int]]] = {}  # video -> (start, length, episode)
    for i, (ep, file, r) in enumerate(parsed):
        if ep != i:
            raise DatasetError(Problem(str(file), f"episode indices must be 0..N-1 in order, found {ep} at "
                                       f"position {i}", key=lf.EPISODE_INDEX))
        length = _as_int(_field(r, "length", file=file, episode=ep), file=file, episode=ep, key="length")
        if length < 1:
            problems.append(Problem(str(file), f"length must be an integer >= 1, got {length}", ep, None, "length"))
        if version == "v3.0":
            loc = {k: _as_int(_field(r, f"data/{k}", file=file, episode=ep), file=file, episode=ep, key=f"data/{k}")
                   for k in ("chunk_index", "file_index")}
            data = root / info["data_path"].format(**loc)
            if "dataset_from_index" in r and "dataset_to_index" in r:
                lo = _as_int(r["dataset_from_index"], file=file, episode=ep, key="dataset_from_index")
                hi = _as_int(r["dataset_to_index"], file=file, episode=ep, key="dataset_to_index")
                if hi - lo != length:
                    problems.append(Problem(str(file), f"length is {length}, but dataset_from_index.."
                                            f"dataset_to_index is {lo}..{hi} ({hi - lo} rows); expected them "
                                            "to agree", ep, None, "length"))
                elif lo != offset:
                    problems.append(Problem(str(file), f"dataset_from_index is {lo}, expected {offset} (the "
                                            "frames of the episodes before)", ep, None, "dataset_from_index"))
            videos = {}
            for k in video_keys:
                loc = {c: _as_int(_field(r, f"videos/{k}/{c}", file=file, episode=ep), file=file, episode=ep,
                                  key=f"videos/{k}/{c}") for c in ("chunk_index", "file_index")}
                path = root / info["video_path"].format(video_key=k, **loc)
                t0 = _time(r, f"videos/{k}/from_timestamp", file=file, episode=ep)
                start = round(t0 * fps)
                videos[k] = (path, start)
                spans.setdefault((k, path), []).append((start, length, ep))
                if f"videos/{k}/to_timestamp" in r:
                    t1 = _time(r, f"videos/{k}/to_timestamp", file=file, episode=ep)
                    if abs((t1 - t0) * fps - length) > 0.5:
                        problems.append(Problem(str(file), f"video time {t0:.6g}..{t1:.6g} s holds "
                                                f"{(t1 - t0) * fps:.6g} frames at {fps:g} fps, expected the "
                                                f"episode's length {length}", ep, None, f"videos/{k}/to_timestamp"))
        else:
            chunk = ep // int(info.get("chunks_size", 1000))
            data = root / info["data_path"].format(episode_chunk=chunk, episode_index=ep)
            videos = {k: (root / info["video_path"].format(episode_chunk=chunk, video_key=k, episode_index=ep), 0)
                      for k in video_keys}
        tasks = r.get("tasks") or ()
        tasks = (tasks,) if isinstance(tasks, str) else tuple(str(t) for t in tasks)
        emb = r.get(lf.EMBODIMENT_COLUMN) or default_embodiment
        out.append(EpisodeMeta(ep, length, tasks, None if emb is None else str(emb), data, videos, file))
        offset += length
    for (key, path), items in spans.items():
        items.sort()
        for (s0, n0, e0), (s1, n1, e1) in zip(items, items[1:]):
            if s0 + n0 > s1:
                problems.append(Problem(str(out[e1].meta_file), f"frames {s1}..{s1 + n1 - 1} of {path} overlap "
                                        f"episode {e0}'s frames {s0}..{s0 + n0 - 1} (expected it to start at "
                                        f"frame {s0 + n0} or later)", e1, None, f"videos/{key}/from_timestamp"))
    return out, problems


def total_problems(info: dict, info_path: Path, *, episodes: int, frames: int, tasks: int) -> list[Problem]:
    """info.json's totals against the episodes and tasks metadata."""
    out = []
    for name, value in (("total_episodes", episodes), ("total_frames", frames), ("total_tasks", tasks)):
        if name in info and info[name] != value:
            out.append(Problem(str(info_path), f"{name} is {info[name]!r}, the metadata holds {value}"))
    return out


def bookkeeping_problems(
    columns: Mapping[str, np.ndarray],
    *,
    file: str,
    episode: int,
    length: int,
    offset: int,
    fps: float,
    tasks: Collection[int],
) -> list[Problem]:
    """Check LeRobot's bookkeeping columns of one episode (those present in ``columns``).

    ``frame_index`` must count ``0..T-1``, ``episode_index`` be the episode's, ``index`` count on
    from ``offset`` (the frames of the episodes before), ``timestamp`` be ``frame_index / fps``
    and ``task_index`` name a task of ``tasks``. Columns of the wrong length or shape are left to
    :func:`~ttp_rl.data.lerobot_format.column_problems`. Reports each column's first bad frame,
    expected vs actual.
    """
    out: list[Problem] = []

    def first_bad(key: str, want, what: str, tol=None) -> None:
        got = columns.get(key)
        if got is None or np.shape(got)[0] != length or np.size(got) != length:
            return  # absent, or reported by column_problems
        got = np.asarray(got).reshape(length)
        want = want(length)
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(got - want) <= tol(want)) if tol is not None else got != want
        if bad.any():
            f = int(np.flatnonzero(bad)[0])
            out.append(Problem(file, f"{what}: expected {want[f].item()!r}, got {got[f].item()!r}",
                               episode, f, key))

    first_bad(lf.FRAME_INDEX, np.arange, "frame_index must count 0..T-1")
    first_bad(lf.EPISODE_INDEX, lambda n: np.full(n, episode), "episode_index must be the episode's")
    first_bad(lf.INDEX, lambda n: np.arange(offset, offset + n), "index must be contiguous over the dataset")
    first_bad(lf.TIMESTAMP, lambda n: np.arange(n) / fps,
              f"timestamp must be frame_index / fps (within {TIMESTAMP_TOLERANCE_S} s)",
              lambda want: TIMESTAMP_TOLERANCE_S + np.spacing(np.abs(want).astype(np.float32)))
    ti = columns.get(lf.TASK_INDEX)
    if ti is not None and np.size(ti) == np.shape(ti)[0] == length:
        ti = np.asarray(ti).reshape(-1)
        bad = ~np.isin(ti, list(tasks))
        if bad.any():
            f = int(np.flatnonzero(bad)[0])
            out.append(Problem(file, f"task_index {ti[f].item()!r} is not in the tasks table "
                               f"(expected one of {sorted(tasks)})", episode, f, lf.TASK_INDEX))
    return out
