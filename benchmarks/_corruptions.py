"""The loader fuzz's catalogue: seeded corruptions of the small dataset of :mod:`_soak_dataset`.

Each corruption edits a fresh copy of the clean dataset and returns a :class:`Where`: what a clean
rejection must name -- the file (one of ``files``, relative to the dataset root), and where they
apply the episode, frame and key. Positions and values are drawn from the case's generator, so a
seed gives the same corruption every run. ``quick`` marks the subset the CI test runs; ``garble``
the cases of random bytes, the only ones allowed to end ``harmless`` (see ``soak_data.py``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import _soak_dataset as sd
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ttp_rl.data import lerobot_format as lf


@dataclass(frozen=True)
class Where:
    files: tuple[str, ...]
    episode: int | tuple[int, ...] | None = None
    frame: int | None = None
    key: str | None = None


@dataclass(frozen=True)
class Case:
    name: str
    version: str
    apply: Callable[[Path, np.random.Generator], Where]
    quick: bool
    #: random bytes: the draw may hit only bytes nothing reads (may end ``harmless``)
    garble: bool = False


CASES: list[Case] = []


def case(name: str, *, version: str = "v3.0", quick: bool = False, garble: bool = False):
    def register(fn):
        CASES.append(Case(name, version, fn, quick, garble))
        return fn
    return register


def _w(*files: str, episode=None, frame=None, key=None) -> Where:
    return Where(files, episode, frame, key)


def _frame(rng, ep: int) -> int:
    return int(rng.integers(0, sd.LENGTHS[ep]))


# -- data parquet files ------------------------------------------------------------------------
@case("parquet_truncated", quick=True)
def _(root, rng):
    sd.truncate(root / sd.DATA[0], rng, keep=(0.3, 0.95))
    return _w(sd.DATA[0], episode=0)


@case("parquet_garbled_page", quick=True, garble=True)
def _(root, rng):  # bytes inside episode 1's tactile pages: values change, the structure holds
    off, size = sd.column_chunk(root / sd.DATA[0], lf.TACTILE_LEFT, row_group=1)
    sd.garble(root / sd.DATA[0], rng, lo=off + size // 2, hi=off + size, count=4)
    return _w(sd.DATA[0], episode=0)


@case("parquet_footer_garbled", garble=True)
def _(root, rng):
    size = (root / sd.DATA[2]).stat().st_size
    sd.garble(root / sd.DATA[2], rng, lo=size - 400, hi=size - 8)
    return _w(sd.DATA[2], episode=2)


@case("parquet_empty_file")
def _(root, rng):
    (root / sd.DATA[2]).write_bytes(b"")
    return _w(sd.DATA[2], episode=2)


@case("parquet_not_parquet")
def _(root, rng):
    (root / sd.DATA[0]).write_text(json.dumps({"observation.state": [[0.0] * 200] * 11}))
    return _w(sd.DATA[0], episode=0)


@case("parquet_missing", quick=True)
def _(root, rng):
    (root / sd.DATA[2]).unlink()
    return _w(sd.DATA[2], episode=2)


# -- values ----------------------------------------------------------------------------------
def _set_value(root, rng, ep: int, key: str, value: float) -> Where:
    f = _frame(rng, ep)
    col = int(rng.integers(0, 200 if key in (lf.STATE, lf.ACTION) else 10))

    def edit(a):
        a[sd.FIRST[ep] + f, col] = value
    sd.edit_values(root / sd.DATA[ep], key, edit)
    return _w(sd.DATA[ep], episode=ep, frame=f, key=key)


@case("nan_state", quick=True)
def _(root, rng):
    return _set_value(root, rng, 1, lf.STATE, math.nan)


@case("inf_action")
def _(root, rng):
    return _set_value(root, rng, 2, lf.ACTION, math.inf)


@case("tactile_out_of_range", quick=True)
def _(root, rng):
    return _set_value(root, rng, 0, lf.TACTILE_RIGHT, float(rng.uniform(1.01, 3.0)))


@case("tactile_negative")
def _(root, rng):
    return _set_value(root, rng, 1, lf.TACTILE_LEFT, -float(rng.uniform(0.01, 1.0)))


@case("nan_mano_unused_by_training")
def _(root, rng):
    return _set_value(root, rng, 2, lf.mano_feature("right", "betas"), math.nan)


@case("nan_timestamp")
def _(root, rng):
    f = _frame(rng, 0)

    def edit(a):
        a[f] = np.nan
    sd.edit_values(root / sd.DATA[0], lf.TIMESTAMP, edit)
    return _w(sd.DATA[0], episode=0, frame=f, key=lf.TIMESTAMP)


# -- vector lengths, nulls, dtypes, columns ----------------------------------------------------
@case("vector_too_short", quick=True)
def _(root, rng):
    def edit(t):
        a = np.stack(t.column(lf.STATE).to_numpy(zero_copy_only=False))[:, :199]
        return sd.set_column(t, lf.STATE, pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), 199))
    sd.edit_table(root / sd.DATA[0], edit)
    return _w(sd.DATA[0], episode=0, key=lf.STATE)


@case("vector_ragged_row")
def _(root, rng):
    f = _frame(rng, 1)

    def edit(t):
        rows = [list(r) for r in t.column(lf.TACTILE_LEFT).to_pylist()]
        rows[sd.FIRST[1] + f] = rows[sd.FIRST[1] + f][:350]
        return sd.set_column(t, lf.TACTILE_LEFT, pa.array(rows, pa.list_(pa.float32())))
    sd.edit_table(root / sd.DATA[1], edit)
    return _w(sd.DATA[1], episode=1, frame=f, key=lf.TACTILE_LEFT)


@case("null_row")
def _(root, rng):
    f = _frame(rng, 0)

    def edit(t):
        rows = t.column(lf.ACTION).to_pylist()
        rows[f] = None
        return sd.set_column(t, lf.ACTION, pa.array(rows, pa.list_(pa.float32(), 200)))
    sd.edit_table(root / sd.DATA[0], edit)
    return _w(sd.DATA[0], episode=0, frame=f, key=lf.ACTION)


@case("mask_stored_as_float")
def _(root, rng):
    def edit(t):
        col = t.column(lf.STATE_MASK).combine_chunks()
        flat = pc.cast(col.flatten(), pa.float32())
        return sd.set_column(t, lf.STATE_MASK, pa.FixedSizeListArray.from_arrays(flat, 200))
    sd.edit_table(root / sd.DATA[2], edit)
    return _w(sd.DATA[2], episode=2, key=lf.STATE_MASK)


@case("column_missing", quick=True)
def _(root, rng):
    sd.edit_table(root / sd.DATA[2], lambda t: t.drop_columns([lf.TACTILE_AVAILABLE]))
    return _w(sd.DATA[2], episode=2, key=lf.TACTILE_AVAILABLE)


@case("column_extra_undeclared")
def _(root, rng):
    extra = pa.array(rng.standard_normal(11).astype(np.float32))
    sd.edit_table(root / sd.DATA[0], lambda t: t.append_column("observation.extra", extra))
    return _w(sd.DATA[0], episode=0, key="observation.extra")


# -- info.json -------------------------------------------------------------------------------
@case("info_missing", quick=True)
def _(root, rng):
    (root / sd.INFO).unlink()
    return _w(sd.INFO)


@case("info_truncated")
def _(root, rng):
    sd.truncate(root / sd.INFO, rng, keep=(0.2, 0.9))
    return _w(sd.INFO)


@case("info_not_an_object")
def _(root, rng):
    (root / sd.INFO).write_text("[1, 2, 3]")
    return _w(sd.INFO)


@case("info_unknown_version")
def _(root, rng):
    sd.edit_info(root, lambda i: i.update(codebase_version="v1.6"))
    return _w(sd.INFO, key="codebase_version")


@case("info_fps_missing")
def _(root, rng):
    sd.edit_info(root, lambda i: i.pop("fps"))
    return _w(sd.INFO, key="fps")


@case("info_fps_zero", quick=True)
def _(root, rng):
    sd.edit_info(root, lambda i: i.update(fps=0))
    return _w(sd.INFO, key="fps")


@case("info_fps_lying")
def _(root, rng):  # 60 instead of 30: timestamps and video times disagree with it
    sd.edit_info(root, lambda i: i.update(fps=60))
    return _w(sd.META, sd.DATA[0], episode=0)


@case("info_total_frames_lying", quick=True)
def _(root, rng):
    sd.edit_info(root, lambda i: i.update(total_frames=int(rng.integers(16, 1000))))
    return _w(sd.INFO, key="total_frames")


@case("info_features_not_a_mapping")
def _(root, rng):
    sd.edit_info(root, lambda i: i.update(features=list(i["features"])))
    return _w(sd.INFO, key="features")


@case("info_feature_without_shape")
def _(root, rng):
    sd.edit_info(root, lambda i: i["features"][lf.STATE].pop("shape"))
    return _w(sd.INFO, key=lf.STATE)


@case("info_feature_missing")
def _(root, rng):  # the data still holds the column
    sd.edit_info(root, lambda i: i["features"].pop(lf.TACTILE_RIGHT))
    return _w(sd.INFO, sd.DATA[0], key=lf.TACTILE_RIGHT)


@case("info_feature_extra")
def _(root, rng):  # declared, but no data file holds it
    spec = {"dtype": "float32", "shape": [3], "names": None}
    sd.edit_info(root, lambda i: i["features"].update({"observation.extra": spec}))
    return _w(sd.DATA[0], episode=0, key="observation.extra")


@case("info_feature_wrong_shape")
def _(root, rng):
    sd.edit_info(root, lambda i: i["features"][lf.TACTILE_LEFT].update(shape=[350]))
    return _w(sd.INFO, sd.DATA[0], key=lf.TACTILE_LEFT)


@case("info_huge_video_size")
def _(root, rng):
    sd.edit_info(root, lambda i: i["features"][sd.EGO].update(shape=[65536, 65536, 3]))
    return _w(sd.INFO, sd.VIDEO[0], key=sd.EGO)


@case("info_data_path_broken")
def _(root, rng):
    sd.edit_info(root, lambda i: i.update(data_path="data/{chunk}/{nonsense}.parquet"))
    return _w(sd.INFO, key="data_path")
