"""Small real datasets for the data tests (written with ttp_rl's writer; no mocks)."""

from __future__ import annotations

import numpy as np

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.writer import LeRobotWriter


def smooth_frames(T: int, h: int, w: int, seed: int) -> np.ndarray:
    """uint8 [T, h, w, 3]: moving colour gradients (compressible, so PSNR is meaningful)."""
    yy, xx = np.meshgrid(np.linspace(0, 1, h), np.linspace(0, 1, w), indexing="ij")
    t = np.arange(T)[:, None, None] / max(T, 1)
    r = 0.5 + 0.4 * np.sin(np.pi * (xx + t + 0.1 * seed))
    g = 0.5 + 0.4 * np.cos(np.pi * (yy - t))
    b = np.broadcast_to(0.3 + 0.4 * xx * yy, r.shape)
    return (np.stack([r, g, b], -1) * 255).round().astype(np.uint8)


def make_episode(T: int, *, seed: int, cameras: dict | None = None, mano_sides=()) -> dict:
    """Frames of one episode; values encode (seed, frame) so windows can be checked exactly."""
    cameras = {"ego": (32, 32)} if cameras is None else cameras
    rng = np.random.default_rng(seed)
    t = np.arange(T, dtype=np.float32)
    frames = {}
    for cam, (h, w) in cameras.items():
        frames[lf.image_feature(cam)] = smooth_frames(T, h, w, seed)
    state = rng.standard_normal((T, 200)).astype(np.float32)
    state[:, 0] = seed * 1000 + t  # dim 0 identifies (episode seed, frame)
    action = rng.standard_normal((T, 200)).astype(np.float32)
    action[:, 0] = seed * 1000 + t
    frames[lf.STATE] = state
    frames[lf.STATE_MASK] = np.tile(np.arange(200) < 20 + seed % 3, (T, 1))
    frames[lf.ACTION] = action
    frames[lf.ACTION_MASK] = np.tile(np.arange(200) < 20 + seed % 3, (T, 1))
    left = rng.uniform(0, 1, (T, 351)).astype(np.float32)
    left[:, 0] = t / 1000.0  # taxel 0 identifies the frame
    frames[lf.TACTILE_LEFT] = left
    frames[lf.TACTILE_RIGHT] = rng.uniform(0, 1, (T, 351)).astype(np.float32)
    frames[lf.TACTILE_AVAILABLE] = np.tile(np.array([True, seed % 2 == 0]), (T, 1))
    for side in mano_sides:
        for field, size in lf.MANO_FIELDS.items():
            frames[lf.mano_feature(side, field)] = rng.standard_normal((T, size)).astype(np.float32)
    return frames


def write_dataset(
    root,
    lengths=(12, 7, 20),
    *,
    cameras: dict | None = None,
    mano_sides=(),
    version: str = "v3.0",
    fps: float = 30,
    embodiments=None,
    frames_per_file: int = 50_000,
) -> list[dict]:
    """Write a dataset of len(lengths) episodes; returns the episodes' frames."""
    cameras = {"ego": (32, 32)} if cameras is None else cameras
    feats = lf.tactile_features(cameras=cameras, mano_sides=mano_sides)
    w = LeRobotWriter(root, fps=fps, features=feats, embodiment="human_mano",
                      codebase_version=version, frames_per_file=frames_per_file)
    episodes = []
    for i, T in enumerate(lengths):
        ep = make_episode(T, seed=i, cameras=cameras, mano_sides=mano_sides)
        emb = embodiments[i] if embodiments else "human_mano"
        w.add_episode(ep, task=f"task number {i % 2}", embodiment=emb)
        episodes.append(ep)
    w.finalize()
    return episodes


def rewrite_column(path, key: str, edit) -> None:
    """Rewrite one column of a parquet file: ``edit(np.ndarray [N, n]) -> np.ndarray [N, m]``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    col = table.column(key).combine_chunks()
    arr = col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), -1).copy()
    arr = edit(arr)
    new = pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1)), arr.shape[1])
    pq.write_table(table.set_column(table.schema.get_field_index(key), key, new), path)


def set_episode_field(root, episode: int, field: str, value) -> None:
    """Change one field of one episode in a v3.0 dataset's episodes metadata."""
    import glob

    import pyarrow as pa
    import pyarrow.parquet as pq

    (path,) = glob.glob(f"{root}/meta/episodes/chunk-000/file-000.parquet")
    rows = pq.read_table(path).to_pylist()
    rows[episode][field] = value
    pq.write_table(pa.Table.from_pylist(rows), path)


def drop_video_checksums(root) -> None:
    """Remove the videos' sha256 the writer records (as in a dataset written elsewhere), so a
    re-encoded video is judged by its frames alone."""
    import json

    path = root / lf.INFO_PATH
    info = json.loads(path.read_text())
    info[lf.TTP_INFO_KEY].pop(lf.VIDEO_SHA256_KEY)
    path.write_text(json.dumps(info))
