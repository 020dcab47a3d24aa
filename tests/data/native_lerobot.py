"""An independent writer of LeRobot's v3.0 layout in a robot's NATIVE units (what LeRobot 0.4's
``LeRobotDataset.create`` writes: one data parquet, per-episode metadata parquet, tasks parquet,
AV1 videos back to back, image features as PNG bytes), written from LeRobot's format description,
not with ttp_rl's writer, so the importer is tested against files ttp_rl did not make."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

DEFAULTS = {k: {"dtype": d, "shape": [1], "names": None} for k, d in (
    ("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
    ("index", "int64"), ("task_index", "int64"))}


def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def _encode_av1(path: Path, frames: np.ndarray, fps: int) -> None:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libsvtav1", rate=fps)
        stream.height, stream.width = frames.shape[1:3]
        stream.pix_fmt = "yuv420p"
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def write_native_v3(root: Path, *, fps: int, features: dict, episodes: list[dict],
                    robot_type: str = "my_robot", version: str = "v3.0") -> Path:
    """``episodes``: ``{"task": str, "columns": {feature: [T, ...] array}}``; video features
    (``dtype: video``) and image features (``dtype: image``) take uint8 ``[T, H, W, 3]``.
    ``version="v2.1"`` writes LeRobot's previous layout (a file per episode)."""
    root = Path(root)
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    tasks = sorted({e["task"] for e in episodes})
    videos = [k for k, s in features.items() if s["dtype"] == "video"]
    columns: dict[str, list] = {k: [] for k in [*features, *DEFAULTS] if k not in videos}
    ep_rows, start = [], 0
    for i, ep in enumerate(episodes):
        T = len(next(iter(ep["columns"].values())))
        for k, spec in features.items():
            if k in videos:
                continue
            value = ep["columns"][k]
            columns[k] += ([{"bytes": _png(v), "path": None} for v in value]
                           if spec["dtype"] == "image" else list(np.asarray(value)))
        columns["timestamp"] += list(np.arange(T, dtype=np.float32) / fps)
        columns["frame_index"] += list(range(T))
        columns["episode_index"] += [i] * T
        columns["index"] += list(range(start, start + T))
        columns["task_index"] += [tasks.index(ep["task"])] * T
        row = {"episode_index": i, "tasks": [ep["task"]], "length": T,
               "data/chunk_index": 0, "data/file_index": 0,
               "dataset_from_index": start, "dataset_to_index": start + T}
        for k in videos:
            row |= {f"videos/{k}/chunk_index": 0, f"videos/{k}/file_index": 0,
                    f"videos/{k}/from_timestamp": start / fps,
                    f"videos/{k}/to_timestamp": (start + T) / fps}
        ep_rows.append(row)
        start += T
    arrays = {}
    for k, values in columns.items():
        spec = {**features, **DEFAULTS}[k]
        if spec["dtype"] == "image":
            arrays[k] = pa.array(values, pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
        elif spec["shape"] == [1]:
            arrays[k] = pa.array(np.asarray(values).reshape(-1).astype(spec["dtype"]))
        else:
            flat = np.stack(values).astype(spec["dtype"])  # [N, D]
            arrays[k] = pa.array(list(flat), pa.list_(pa.from_numpy_dtype(flat.dtype)))
    table = pa.table(arrays)
    if version == "v2.1":  # one parquet and one video per episode, JSON-lines metadata
        shutil.rmtree(root / "meta" / "episodes")  # v3.0's folder, made above
        for row in ep_rows:
            i, a, b = row["episode_index"], row["dataset_from_index"], row["dataset_to_index"]
            pq.write_table(table.slice(a, b - a),
                           root / "data" / "chunk-000" / f"episode_{i:06d}.parquet")
            for k in videos:
                _encode_av1(root / "videos" / "chunk-000" / k / f"episode_{i:06d}.mp4",
                            episodes[i]["columns"][k], fps)
        (root / "meta" / "episodes.jsonl").write_text("".join(
            json.dumps({"episode_index": r["episode_index"], "tasks": r["tasks"],
                        "length": r["length"]}) + "\n" for r in ep_rows))
        (root / "meta" / "tasks.jsonl").write_text("".join(
            json.dumps({"task_index": i, "task": t}) + "\n" for i, t in enumerate(tasks)))
    else:
        pq.write_table(table, root / "data" / "chunk-000" / "file-000.parquet")
        for k in videos:
            frames = np.concatenate([e["columns"][k] for e in episodes])
            _encode_av1(root / "videos" / k / "chunk-000" / "file-000.mp4", frames, fps)
        pq.write_table(pa.Table.from_pylist(ep_rows),
                       root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
        pq.write_table(pa.table({"task_index": list(range(len(tasks))), "task": tasks}),
                       root / "meta" / "tasks.parquet")
    info = {"codebase_version": version, "robot_type": robot_type, "fps": fps,
            "total_episodes": len(episodes), "total_frames": start, "total_tasks": len(tasks),
            "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            "features": {**features, **DEFAULTS}, "splits": {"train": f"0:{len(episodes)}"}}
    if version == "v2.1":
        info["data_path"] = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
        info["video_path"] = ("videos/chunk-{episode_chunk:03d}/{video_key}/"
                              "episode_{episode_index:06d}.mp4")
    for k in videos:
        info["features"][k]["info"] = {"video.codec": "av1", "video.fps": fps}
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    return root


#: an arm with an Inspire-style 6-DoF hand and a cell-grid skin, described by an embodiment file
ARM_HAND = {
    "name": "test_arm_inspire", "hands": ["right"],
    "fields": [
        {"field": "arm", "slot": "arm_joint_position", "names": {"prefix": "j", "count": 6}},
        {"field": "hand", "slot": "dexhand_position", "names": {"prefix": "h", "count": 6}}],
    "tactile": {"sensor": "cell_grid", "hands": ["right"], "options": {
        "full_scale": 1023,
        "grids": {"index_tip": {"rows": 3, "cols": 3, "regions": ["index_tip"]},
                  "palm": {"rows": 4, "cols": 6,
                           "regions": ["palm_thenar", "palm_hypothenar", "palm_distal"]}}}},
}


def _vec(dim: int) -> dict:
    return {"dtype": "float32", "shape": [dim], "names": [f"d{i}" for i in range(dim)]}


def arm_hand_source(tmp: Path, *, lengths=(18, 22), name: str = "test_arm_inspire"):
    """A native dataset of :data:`ARM_HAND` (12-D state / action, 33 cells of touch, a PNG
    wrist camera) and its embodiment file: ``(root, episodes, embodiment_file)``."""
    import yaml

    emb_file = Path(tmp) / f"{name}.yaml"
    emb_file.write_text(yaml.safe_dump({**ARM_HAND, "name": name}))
    rng = np.random.default_rng(1)
    feats = {"observation.state": _vec(12), "action": _vec(12),
             "observation.tactile.grid": _vec(33),
             "observation.images.wrist": {"dtype": "image", "shape": [16, 16, 3],
                                          "names": ["height", "width", "channels"]}}
    eps = [{"task": "peel the cucumber", "columns": {
        "observation.state": rng.normal(size=(T, 12)).astype(np.float32),
        "action": rng.normal(size=(T, 12)).astype(np.float32),
        "observation.tactile.grid": rng.integers(0, 1024, (T, 33)).astype(np.float32),
        "observation.images.wrist": rng.integers(0, 255, (T, 16, 16, 3), np.uint8)}}
        for T in lengths]
    root = write_native_v3(Path(tmp) / "hand", fps=20, features=feats, episodes=eps)
    return root, eps, emb_file
