"""Dataset check: ``python -m ttp_rl.data.check DIR`` validates a LeRobot dataset written for ttp_rl.

It checks the schema (ttp_rl's features with their dtypes and shapes), the metadata totals, each
episode's lengths, bookkeeping columns (frame_index, episode_index, index, timestamp, task_index),
finiteness, ranges (tactile in [0, 1]), undeclared columns, the embodiment names, the metadata's
consistency (lengths, spans, video times, info.json totals), and each video's frame count and
size (``--decode`` also decodes every frame and checks each video file's sha256 where the writer
recorded one). Each problem is one line
``<file>: episode E frame F key K: <what is wrong, expected vs actual>``; the exit code is 0 when
the dataset is clean and 1 otherwise.

>>> from ttp_rl.data.check import check_dataset
>>> for problem in check_dataset("path/to/dataset"):     # doctest: +SKIP
...     print(problem)
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.lerobot_format import DatasetError
from ttp_rl.data.native import NativeView, is_native, parse_pairs
from ttp_rl.data.reader import TactileDataset, open_dataset
from ttp_rl.data.video import count_frames, decode_frames, video_shape

__all__ = ["Problem", "check_dataset", "main"]

Problem = lf.Problem

#: Features every ttp_rl training dataset has (MANO fields and cameras are optional).
REQUIRED = (lf.STATE, lf.STATE_MASK, lf.ACTION, lf.ACTION_MASK, *lf.TACTILE_BY_HAND.values(), lf.TACTILE_AVAILABLE)


def _split_error(err: Exception, default_file: str) -> list[Problem]:
    """A reader error -> its problems (``"<file>: <message>"`` errors of other kinds split)."""
    if isinstance(err, DatasetError):
        return list(err.problems)
    text = lf.one_line(str(err))
    head, sep, rest = text.partition(": ")
    if sep and (os.sep in head or head.endswith((".json", ".parquet", ".jsonl", ".mp4"))):
        return [Problem(head, rest)]
    return [Problem(default_file, text)]


def _schema_problems(ds: TactileDataset, *, need_stats: bool = True) -> list[Problem]:
    info = str(ds.root / lf.INFO_PATH)
    out = []
    standard = lf.tactile_features(cameras={}, mano_sides=lf.TACTILE_BY_HAND)
    for name in REQUIRED:
        if name not in ds.features:
            out.append(Problem(info, "missing feature (ttp_rl datasets need it)", key=name))
    for name, spec in ds.features.items():
        want = standard.get(name)
        if want is not None and (spec.get("dtype") != want["dtype"] or list(spec.get("shape", [])) != want["shape"]):
            out.append(Problem(info, f"wrong feature spec: expected {want['dtype']} {want['shape']}, "
                               f"got {spec.get('dtype')} {spec.get('shape')}", key=name))
    if need_stats and not (ds.root / lf.STATS_PATH).exists():
        out.append(Problem(str(ds.root / lf.STATS_PATH), "missing"))
    return out


def _video_problems(ds: TactileDataset, decode: bool) -> list[Problem]:
    out = []
    need: dict[tuple[str, Path], tuple[int, int]] = {}  # (key, file) -> (frames used, last episode)
    counts: dict[Path, int | None] = {}
    for meta in ds.episodes:
        for key, (path, start) in meta.videos.items():
            if path not in counts:
                if not path.exists():
                    counts[path] = None
                    out.append(Problem(str(path), "video file is missing", meta.index, None, key))
                    continue
                try:
                    counts[path] = count_frames(path)
                    h, w, _ = lf.feature_shape(ds.features[key])
                    got = video_shape(path)
                    if got != (h, w):
                        out.append(Problem(str(path), f"frame size {got[0]}x{got[1]}, info.json says {h}x{w}", meta.index, None, key))
                except Exception as err:  # noqa: BLE001 -- any demuxer error is a corrupt file
                    counts[path] = None
                    out.append(Problem(str(path), f"unreadable video: {lf.one_line(str(err))}", meta.index, None, key))
                    continue
            n = counts[path]
            if n is None:
                continue
            if start + meta.length > need.get((key, path), (0, 0))[0]:
                need[(key, path)] = (start + meta.length, meta.index)
            if start + meta.length > n:
                first = max(n - start, 0)
                out.append(Problem(str(path), f"short video: the episode needs frames {start}..{start + meta.length - 1} "
                                   f"of the file, it has {n}", meta.index, first, key))
            elif decode:
                try:
                    decode_frames(path, fps=ds.fps, start=start, count=meta.length)
                except ValueError as err:
                    text = lf.one_line(str(err)).removeprefix(f"video {os.fspath(path)!r}: ")
                    out.append(Problem(str(path), f"decode failed: {text}", meta.index, None, key))
    for (key, path), (n_need, last) in need.items():
        n = counts[path]
        bad = ds.video_checksum_problem(path, episode=last, key=key) if decode else None
        if bad is not None:
            out.append(bad)
        if n is not None and n > n_need:
            out.append(Problem(str(path), f"video has {n} frames, its episodes use {n_need} (expected the file to "
                               f"end with episode {last}'s last frame)", last,
                               n_need - ds.episodes[last].videos[key][1], key))
    return out


def check_dataset(root: str | os.PathLike, *, decode: bool = False,
                  native: dict | None = None) -> list[Problem]:
    """Every problem found in the dataset at ``root`` (empty when clean).

    Args:
        root: the dataset folder.

    Keyword Args:
        decode: also decode every video frame and check each video's sha256 where the writer
            recorded one (slower; frame counts are always checked).
        native: the dataset is a native LeRobot one: check it as read through
            :class:`~ttp_rl.data.native.NativeView` with these keyword arguments
            (``embodiment``, optionally ``state``, ``action``, ``tactile``). A native dataset
            checked without it is one problem saying what to pass.
    """
    root = Path(root)
    try:
        ds = source = open_dataset(root, strict=False)
        if native is not None:
            ds = NativeView(source, **native)
    except (FileNotFoundError, ValueError, KeyError) as err:
        return _split_error(err if not isinstance(err, KeyError) else ValueError(err.args[0]),
                            str(root / lf.INFO_PATH))
    if native is None and is_native(ds):
        dims = lf.feature_shape(ds.features[lf.STATE]) if lf.STATE in ds.features else None
        return [Problem(str(root / lf.INFO_PATH), f"a native LeRobot dataset (no {lf.STATE_MASK}, "
                        f"{lf.ACTION_MASK} or {lf.TACTILE_AVAILABLE}; {lf.STATE} {dims}): pass "
                        "--embodiment NAME (a registered name or an embodiment file, .yaml) to "
                        "check it through that robot's adapter, or import it with python -m "
                        "ttp_rl.data.import_lerobot")]
    # a native dataset's stats.json (if any) is of its native space: the unified one's are fit
    problems = ds.metadata_problems + _schema_problems(ds, need_stats=native is None)
    bad_files: set[Path] = set()
    for meta in ds.episodes:
        ep, file = meta.index, str(meta.data_file)
        try:
            ds.embodiment(ep)
        except DatasetError as err:
            problems += err.problems
        if not meta.tasks and lf.TASK_INDEX not in ds.numeric_features:
            problems.append(Problem(str(ds.root / "meta"), "episode has no task", ep, None, "tasks"))
        if meta.data_file in bad_files:
            continue
        try:
            cols = ds.numpy_columns(ep, validate=False)
            problems += ds.episode_problems(ep, cols)
        except (FileNotFoundError, ValueError) as err:
            found = _split_error(err, file)
            if all(p.frame is None and p.key is None for p in found):  # the file itself is unreadable
                bad_files.add(meta.data_file)
            problems += [Problem(p.file, p.message, ep if p.episode is None else p.episode, p.frame, p.key)
                         for p in found]
    problems += _video_problems(source, decode)  # the files on disk (a view decodes them)
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ttp_rl.data.check", description="Check a ttp_rl LeRobot dataset.")
    parser.add_argument("root", help="the dataset folder (holding meta/info.json)")
    parser.add_argument("--decode", action="store_true",
                        help="decode every video frame (and check the videos' sha256) too")
    parser.add_argument("--embodiment", default=None,
                        help="a native LeRobot dataset's embodiment (a registered name or an "
                             "embodiment file, .yaml): check it as mapped into the unified spaces")
    parser.add_argument("--tactile", action="append", default=[], metavar="HAND=FEATURE",
                        help="with --embodiment: the native tactile feature of a hand")
    args = parser.parse_args(argv)
    native = None
    if args.embodiment is not None:
        try:
            native = {"embodiment": args.embodiment,
                      "tactile": parse_pairs(args.tactile, option="tactile")}
        except ValueError as e:
            parser.error(str(e))
    problems = check_dataset(args.root, decode=args.decode, native=native)
    for p in problems:
        sys.stdout.write(f"{p}\n")
    if problems:
        sys.stderr.write(f"{len(problems)} problem(s) in {args.root}\n")
        return 1
    sys.stderr.write(f"ok: {args.root}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
