"""The small clean dataset the loader fuzz corrupts, and the file edits its corruptions use.

The v3.0 dataset has three episodes of 6, 5 and 4 frames in two data files and two video files
(episodes 0 and 1 in ``file-000``, episode 2 in ``file-001``: ``frames_per_file=11``), a 32x32
``ego`` camera and right-hand MANO fields; the v2.1 one has the same episodes, one parquet and one
mp4 each. Every edit here works on plain files (pyarrow, json, bytes, PyAV), never through the
reader under test.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ttp_rl.data import lerobot_format as lf

LENGTHS = (6, 5, 4)
FPS = 30
SIZE = 32
EGO = lf.image_feature("ego")
INFO = lf.INFO_PATH
META = lf.V3_EPISODES_PATH.format(chunk_index=0, file_index=0)
TASKS = lf.V3_TASKS_PATH
#: v3.0: data / video file of each episode, and the episode's first row / frame in it.
DATA = ("data/chunk-000/file-000.parquet",) * 2 + ("data/chunk-000/file-001.parquet",)
VIDEO = tuple(f"videos/{EGO}/chunk-000/file-00{i}.mp4" for i in (0, 0, 1))
FIRST = (0, 6, 0)
#: v2.1 files of episode ``i``.
V21_DATA = "data/chunk-000/episode_{:06d}.parquet"
V21_VIDEO = "videos/chunk-000/" + EGO + "/episode_{:06d}.mp4"


def frames(T: int, seed: int) -> np.ndarray:
    """uint8 ``[T, 32, 32, 3]``: smooth moving gradients (x264 keeps them close)."""
    yy, xx = np.meshgrid(np.linspace(0, 1, SIZE), np.linspace(0, 1, SIZE), indexing="ij")
    t = np.arange(T)[:, None, None] / 8.0
    r = 0.5 + 0.4 * np.sin(np.pi * (xx + t + 0.1 * seed))
    g = 0.5 + 0.4 * np.cos(np.pi * (yy - t))
    b = np.broadcast_to(0.3 + 0.4 * xx * yy, r.shape)
    return (np.stack([r, g, b], -1) * 255).round().astype(np.uint8)


def episode(T: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    mask = np.tile(np.arange(200) < 40, (T, 1))
    out = {
        EGO: frames(T, seed),
        lf.STATE: rng.standard_normal((T, 200)).astype(np.float32),
        lf.STATE_MASK: mask,
        lf.ACTION: rng.standard_normal((T, 200)).astype(np.float32),
        lf.ACTION_MASK: mask,
        lf.TACTILE_LEFT: rng.uniform(0, 1, (T, 351)).astype(np.float32),
        lf.TACTILE_RIGHT: rng.uniform(0, 1, (T, 351)).astype(np.float32),
        lf.TACTILE_AVAILABLE: np.ones((T, 2), bool),
    }
    for field, size in lf.MANO_FIELDS.items():
        out[lf.mano_feature("right", field)] = rng.standard_normal((T, size)).astype(np.float32)
    return out


def write_clean(root: Path, *, version: str = "v3.0") -> Path:
    from ttp_rl.data.writer import LeRobotWriter

    feats = lf.tactile_features(cameras={"ego": (SIZE, SIZE)}, mano_sides=("right",))
    writer = LeRobotWriter(root, fps=FPS, features=feats, embodiment="human_mano",
                           codebase_version=version, frames_per_file=11)
    for i, T in enumerate(LENGTHS):
        writer.add_episode(episode(T, seed=i), task=f"task number {i % 2}")
    return writer.finalize()


# -- edits ------------------------------------------------------------------------------------
def edit_info(root: Path, edit: Callable[[dict], object]) -> None:
    """``edit(info)`` changes the parsed info.json in place (its return value is ignored)."""
    path = root / INFO
    info = json.loads(path.read_text())
    edit(info)
    path.write_text(json.dumps(info))


def edit_table(path: Path, edit: Callable[[pa.Table], pa.Table]) -> None:
    pq.write_table(edit(pq.read_table(path)), path)


def set_column(table: pa.Table, key: str, column: pa.Array) -> pa.Table:
    if key in table.column_names:
        return table.set_column(table.schema.get_field_index(key), key, column)
    return table.append_column(key, column)


def edit_values(path: Path, key: str, edit: Callable[[np.ndarray], None]) -> None:
    """``edit(a)`` changes the column's values ``[rows, n]`` (or ``[rows]``) in place."""
    def fn(table: pa.Table) -> pa.Table:
        col = table.column(key).combine_chunks()
        if pa.types.is_fixed_size_list(col.type):
            a = col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), -1).copy()
            edit(a)
            new = pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])
        else:
            a = col.to_numpy(zero_copy_only=False).copy()
            edit(a)
            new = pa.array(a)
        return set_column(table, key, new)
    edit_table(path, fn)


def edit_episodes(root: Path, edit: Callable[[list[dict]], None]) -> None:
    """``edit(rows)`` changes the v3.0 episodes metadata rows in place."""
    path = root / META
    rows = pq.read_table(path).to_pylist()
    edit(rows)
    pq.write_table(pa.Table.from_pylist(rows), path)


def edit_jsonl(path: Path, edit: Callable[[list[str]], None]) -> None:
    lines = path.read_text().splitlines()
    edit(lines)
    path.write_text("".join(line + "\n" for line in lines))


def garble(path: Path, rng: np.random.Generator, *, lo: int, hi: int, count: int = 8) -> None:
    """XOR ``count`` seeded bytes of ``path[lo:hi]`` with non-zero values."""
    data = bytearray(path.read_bytes())
    for pos in rng.integers(lo, hi, count):
        data[pos] ^= int(rng.integers(1, 256))
    path.write_bytes(bytes(data))


def truncate(path: Path, rng: np.random.Generator, *, keep: tuple[float, float]) -> None:
    """Keep a seeded share in ``keep`` of the file's bytes."""
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * rng.uniform(*keep))])


def column_chunk(path: Path, key: str, row_group: int) -> tuple[int, int]:
    """``(offset, size)`` in bytes of column ``key``'s data in one row group of a parquet file."""
    meta = pq.ParquetFile(path).metadata.row_group(row_group)
    for i in range(meta.num_columns):
        col = meta.column(i)
        if col.path_in_schema.split(".list.")[0] == key:
            start = col.dictionary_page_offset or col.data_page_offset
            return int(start), int(col.total_compressed_size)
    raise KeyError(f"{path}: no column {key!r}")


def mdat(path: Path) -> tuple[int, int]:
    """``(start, end)`` of an mp4's coded frame data (the ``mdat`` box payload)."""
    data = path.read_bytes()
    pos = 0
    while pos + 8 <= len(data):
        size = int.from_bytes(data[pos : pos + 4], "big")
        if data[pos + 4 : pos + 8] == b"mdat":
            return pos + 8, pos + size
        pos += size
    raise ValueError(f"{path}: no mdat box")


def rewrite_video(path: Path, edit: Callable[[np.ndarray], np.ndarray]) -> None:
    """Re-encode an mp4 with ``edit(frames [T, H, W, 3]) -> frames``."""
    from ttp_rl.data.video import VideoFileWriter, decode_frames

    new = edit(decode_frames(path, fps=FPS))
    with VideoFileWriter(path, fps=FPS, height=new.shape[1], width=new.shape[2]) as vw:
        vw.write(new)
