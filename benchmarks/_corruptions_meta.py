"""The loader fuzz's catalogue, continued: episodes metadata, bookkeeping columns, tasks, videos,
and the v2.1 layout (see :mod:`_corruptions` for the conventions)."""

from __future__ import annotations

import math

import _soak_dataset as sd
import numpy as np
from _corruptions import _frame, _w, case

from ttp_rl.data import lerobot_format as lf

FROM_TS = f"videos/{sd.EGO}/from_timestamp"
TO_TS = f"videos/{sd.EGO}/to_timestamp"


# -- episodes metadata -----------------------------------------------------------------------
@case("episodes_meta_missing", quick=True)
def _(root, rng):
    (root / sd.META).unlink()
    return _w("meta/episodes")


@case("episodes_meta_truncated")
def _(root, rng):
    sd.truncate(root / sd.META, rng, keep=(0.3, 0.95))
    return _w(sd.META)


@case("episode_index_gap", quick=True)
def _(root, rng):
    sd.edit_episodes(root, lambda rows: rows[2].update(episode_index=3))
    return _w(sd.META)


@case("episode_index_duplicate")
def _(root, rng):
    sd.edit_episodes(root, lambda rows: rows[2].update(episode_index=1))
    return _w(sd.META)


@case("episode_length_lying")
def _(root, rng):
    ep = int(rng.integers(0, 3))
    sd.edit_episodes(root, lambda rows: rows[ep].update(length=sd.LENGTHS[ep] + int(rng.integers(1, 9))))
    return _w(sd.META, sd.DATA[ep], episode=ep)


@case("episode_length_huge", quick=True)
def _(root, rng):  # a consistent liar: spans, video times and info.json's total agree with it
    huge = 10**12

    def edit(rows):
        r = rows[2]
        r.update(length=huge, dataset_to_index=r["dataset_from_index"] + huge)
        r[TO_TS] = r[FROM_TS] + huge / sd.FPS
    sd.edit_episodes(root, edit)
    sd.edit_info(root, lambda i: i.update(total_frames=sum(sd.LENGTHS[:2]) + huge))
    return _w(sd.DATA[2], sd.VIDEO[2], episode=2)


@case("episode_length_negative")
def _(root, rng):
    sd.edit_episodes(root, lambda rows: rows[0].update(length=-int(rng.integers(1, 6))))
    return _w(sd.META, episode=0, key="length")


@case("episode_field_missing")
def _(root, rng):
    sd.edit_episodes(root, lambda rows: [r.pop("data/file_index") for r in rows])
    return _w(sd.META, key="data/file_index")


@case("episode_data_pointer_wrong")
def _(root, rng):
    sd.edit_episodes(root, lambda rows: rows[2].update({"data/file_index": 7}))
    return _w("data/chunk-000/file-007.parquet", episode=2)


@case("episode_video_time_shifted", quick=True)
def _(root, rng):  # episode 1 starts k frames early (its end moved too): it overlaps episode 0
    k = int(rng.integers(1, 4))

    def edit(rows):
        rows[1][FROM_TS] -= k / sd.FPS
        rows[1][TO_TS] -= k / sd.FPS
    sd.edit_episodes(root, edit)
    return _w(sd.META, episode=1, key=FROM_TS)


@case("episode_video_time_nan")
def _(root, rng):
    sd.edit_episodes(root, lambda rows: rows[1].update({FROM_TS: math.nan}))
    return _w(sd.META, episode=1, key=FROM_TS)


@case("unknown_embodiment", quick=True)
def _(root, rng):
    sd.edit_episodes(root, lambda rows: rows[2].update(embodiment="octopus"))
    return _w(sd.META, episode=2, key=lf.EMBODIMENT_COLUMN)


@case("no_embodiment_anywhere")
def _(root, rng):
    sd.edit_episodes(root, lambda rows: [r.pop(lf.EMBODIMENT_COLUMN) for r in rows])

    def edit(info):
        info["robot_type"] = None
        info[lf.TTP_INFO_KEY]["embodiments"] = []
    sd.edit_info(root, edit)
    return _w(sd.META, episode=0, key=lf.EMBODIMENT_COLUMN)


# -- bookkeeping columns and tasks -----------------------------------------------------------
def _edit_int(root, ep: int, key: str, edit) -> None:
    def fn(a):
        edit(a[sd.FIRST[ep] : sd.FIRST[ep] + sd.LENGTHS[ep]])
    sd.edit_values(root / sd.DATA[ep], key, fn)


@case("frame_index_gap", quick=True)
def _(root, rng):
    f = int(rng.integers(1, sd.LENGTHS[1]))

    def edit(a):
        a[f:] += 1
    _edit_int(root, 1, lf.FRAME_INDEX, edit)
    return _w(sd.DATA[1], episode=1, frame=f, key=lf.FRAME_INDEX)


@case("data_episode_index_wrong")
def _(root, rng):
    def edit(a):
        a[:] = 3
    _edit_int(root, 1, lf.EPISODE_INDEX, edit)
    return _w(sd.DATA[1], episode=1)


@case("global_index_gap")
def _(root, rng):
    def edit(a):
        a[:] += 1
    _edit_int(root, 2, lf.INDEX, edit)
    return _w(sd.DATA[2], episode=2, frame=0, key=lf.INDEX)


@case("timestamp_wrong")
def _(root, rng):
    f = _frame(rng, 2)

    def edit(a):
        a[f] += 0.5
    _edit_int(root, 2, lf.TIMESTAMP, edit)
    return _w(sd.DATA[2], episode=2, frame=f, key=lf.TIMESTAMP)


@case("task_index_unknown")
def _(root, rng):
    f = _frame(rng, 1)

    def edit(a):
        a[f] = 7
    _edit_int(root, 1, lf.TASK_INDEX, edit)
    return _w(sd.DATA[1], episode=1, frame=f, key=lf.TASK_INDEX)


@case("tasks_missing")
def _(root, rng):
    (root / sd.TASKS).unlink()
    return _w(sd.TASKS)


@case("tasks_garbled", garble=True)
def _(root, rng):
    size = (root / sd.TASKS).stat().st_size
    sd.garble(root / sd.TASKS, rng, lo=0, hi=size, count=24)
    return _w(sd.TASKS)


# -- videos ----------------------------------------------------------------------------------
@case("video_missing", quick=True)
def _(root, rng):
    (root / sd.VIDEO[2]).unlink()
    return _w(sd.VIDEO[2], episode=2, key=sd.EGO)


@case("video_truncated")
def _(root, rng):
    sd.truncate(root / sd.VIDEO[0], rng, keep=(0.2, 0.9))
    return _w(sd.VIDEO[0], episode=0, key=sd.EGO)


@case("video_short", quick=True)
def _(root, rng):  # episode 1 (frames 6..10) loses its last k frames; re-encoding changed episode
    k = int(rng.integers(1, 4))  # 0's bytes too, so its read may be the first refused
    sd.rewrite_video(root / sd.VIDEO[0], lambda f: f[: len(f) - k])
    return _w(sd.VIDEO[0], episode=(0, 1), key=sd.EGO)


@case("video_long", quick=True)
def _(root, rng):
    k = int(rng.integers(1, 6))
    sd.rewrite_video(root / sd.VIDEO[2], lambda f: np.concatenate([f, f[:k]]))
    return _w(sd.VIDEO[2], episode=2, key=sd.EGO)


@case("video_wrong_size")
def _(root, rng):
    sd.rewrite_video(root / sd.VIDEO[0], lambda f: np.ascontiguousarray(f[:, ::2, ::2]))
    return _w(sd.VIDEO[0], episode=0, key=sd.EGO)


@case("video_garbled_frames", quick=True, garble=True)
def _(root, rng):  # coded frame bytes only: the container still parses
    lo, hi = sd.mdat(root / sd.VIDEO[0])
    sd.garble(root / sd.VIDEO[0], rng, lo=lo, hi=hi, count=8)
    return _w(sd.VIDEO[0], key=sd.EGO)


@case("video_index_garbled", garble=True)
def _(root, rng):  # the moov box (sample tables) after the frames
    _, end = sd.mdat(root / sd.VIDEO[2])
    sd.garble(root / sd.VIDEO[2], rng, lo=end + 8, hi=(root / sd.VIDEO[2]).stat().st_size, count=8)
    return _w(sd.VIDEO[2], episode=2, key=sd.EGO)


@case("video_not_a_video")
def _(root, rng):
    (root / sd.VIDEO[2]).write_text("not a video\n")
    return _w(sd.VIDEO[2], episode=2, key=sd.EGO)


# -- the v2.1 layout -------------------------------------------------------------------------
@case("v21_episodes_line_garbled", version="v2.1", quick=True)
def _(root, rng):
    sd.edit_jsonl(root / lf.V21_EPISODES_PATH, lambda lines: lines.__setitem__(1, lines[1][:-7]))
    return _w(lf.V21_EPISODES_PATH)


@case("v21_episodes_line_not_an_object", version="v2.1")
def _(root, rng):
    sd.edit_jsonl(root / lf.V21_EPISODES_PATH, lambda lines: lines.__setitem__(2, "42"))
    return _w(lf.V21_EPISODES_PATH)


@case("v21_tasks_field_missing", version="v2.1")
def _(root, rng):
    sd.edit_jsonl(root / lf.V21_TASKS_PATH, lambda lines: lines.__setitem__(0, '{"task": "x"}'))
    return _w(lf.V21_TASKS_PATH, key="task_index")


@case("v21_chunks_size_lying", version="v2.1")
def _(root, rng):  # episode 2 is looked for in chunk-001
    sd.edit_info(root, lambda i: i.update(chunks_size=2))
    return _w("data/chunk-001/episode_000002.parquet", episode=2)


@case("v21_video_long", version="v2.1")
def _(root, rng):
    k = int(rng.integers(1, 6))
    sd.rewrite_video(root / sd.V21_VIDEO.format(1), lambda f: np.concatenate([f, f[:k]]))
    return _w(sd.V21_VIDEO.format(1), episode=1, key=sd.EGO)


@case("v21_parquet_truncated", version="v2.1")
def _(root, rng):
    sd.truncate(root / sd.V21_DATA.format(1), rng, keep=(0.3, 0.95))
    return _w(sd.V21_DATA.format(1), episode=1)
