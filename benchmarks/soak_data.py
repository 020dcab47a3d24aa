"""Loader fuzz: seeded corruptions of a small dataset through the check, the reader and the sampler.

Writes a small clean LeRobot dataset (v3.0: three episodes in two data and two video files, a
32x32 camera, MANO fields; and its v2.1 twin), checks that the clean ones pass all three stages,
then applies each corruption of the catalogue (:mod:`_corruptions`, :mod:`_corruptions_meta`) to
a fresh copy and runs, in a forked child under a timeout:

- ``check``: :func:`ttp_rl.data.check.check_dataset` with ``decode=True`` (``check_fast``: without,
  as ``recipes/pretrain_bc.py`` runs it) must report a problem naming the case's file (and
  episode / frame / key where they apply);
- ``reader``: :func:`ttp_rl.data.reader.open_dataset`, then every episode's columns, frames, task
  and embodiment (:meth:`~ttp_rl.data.reader.TactileDataset.episode`);
- ``sampler``: :class:`ttp_rl.data.samples.TactileChunkDataset` (the pre-training recipe's) and
  every batch of :func:`~ttp_rl.data.samples.make_dataloader`.

A clean rejection by the reader or the sampler is a ``ValueError`` / ``FileNotFoundError`` (or a
ttp_rl error class) whose message is one line naming the file, and the episode / frame / key where
the case says they apply. Anything else is a failure: data accepted, another exception type
(``unclean``), a multi-line or unlocated message, or no answer within the timeout (``hang``) --
except ``harmless``: a random garble (the catalogue's ``garble`` cases only) that hit only bytes
nothing reads (a parquet footer's statistics, say), so that the reader and the sampler return
exactly the clean dataset's content (compared by digest); those are counted apart, never as
rejected. The LAST line printed is one
JSON object (cases, rejected_cleanly, harmless, failures, by_case, seconds, machine).

    python benchmarks/soak_data.py [--quick] [--seed 0] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import multiprocessing as mp
import re
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

import _corruptions
import _corruptions_meta  # noqa: F401 -- registers the rest of the catalogue
import _soak_dataset as sd
import numpy as np

from ttp_rl.train.precision import cpu_info

STAGES = ("check", "reader", "sampler")
CLEAN_TYPES = (ValueError, FileNotFoundError)


class _Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise _Timeout()


def judge(err: BaseException, root: Path, where: _corruptions.Where) -> tuple[str, str]:
    """``(verdict, why)`` of an exception raised by the reader or the sampler."""
    msg = str(err)
    kind = type(err)
    if not (kind in CLEAN_TYPES or kind.__module__.startswith("ttp_rl.")):
        return "unclean", f"{kind.__module__}.{kind.__name__} escaped"
    return _located(msg, root, where)


def _located(msg: str, root: Path, where: _corruptions.Where) -> tuple[str, str]:
    if not msg or "\n" in msg:
        return "unclean", "not one line"
    if not any(str(root / f) in msg for f in where.files):
        return "unlocated", f"names none of {list(where.files)}"
    for label, value in (("episode", where.episode), ("frame", where.frame)):
        options = value if isinstance(value, tuple) else (value,)
        if value is not None and not any(re.search(rf"\b{label} {v}\b", msg) for v in options):
            return "unlocated", f"does not name {label} {' or '.join(map(str, options))}"
    if where.key is not None and where.key not in msg:
        return "unlocated", f"does not name key {where.key}"
    return "rejected", ""


def _run_stage(fn, root: Path, where, timeout: int) -> dict:
    """Run ``fn`` under an alarm; an exception is judged (``value`` holds ``fn``'s result)."""
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(timeout)
    try:
        value = fn()
        signal.alarm(0)
        return {"verdict": "accepted", "value": value}
    except _Timeout:
        return {"verdict": "hang", "message": f"no answer within {timeout} s"}
    except Exception as err:  # noqa: BLE001 -- judged: a bare error type is a failure
        signal.alarm(0)
        verdict, why = judge(err, root, where)
        return {"verdict": verdict, "why": why, "type": type(err).__name__, "message": str(err)}


def _check_stage(root: Path, where, timeout: int) -> tuple[dict, str]:
    """The check's verdict (a problem naming the place), and whether the fast check saw any."""
    from ttp_rl.data.check import check_dataset

    fast = _run_stage(lambda: check_dataset(root), root, where, timeout)
    res = _run_stage(lambda: check_dataset(root, decode=True), root, where, timeout)
    fast_verdict = ("rejected" if fast["value"] else "accepted") if "value" in fast else fast["verdict"]
    if "value" not in res:  # the check itself raised: it must report, not raise
        res["verdict"] = "crashed" if res["verdict"] != "hang" else "hang"
        return res, fast_verdict
    problems = [str(p) for p in res.pop("value")]
    located = [(text, _located(text, root, where)) for text in problems]
    hits = [text for text, (v, _) in located if v == "rejected"]
    if not problems:
        return {"verdict": "accepted", "message": ""}, fast_verdict
    if hits:
        return {"verdict": "rejected", "message": hits[0], "problems": len(problems)}, fast_verdict
    return {"verdict": "unlocated", "why": located[0][1][1], "message": located[0][0]}, fast_verdict


def _stages(root: Path, where, cache: Path, timeout: int, clean_digests: dict | None) -> dict:
    from ttp_rl.data.reader import open_dataset
    from ttp_rl.data.samples import TactileChunkDataset, make_dataloader

    out = {}
    out["check"], out["check_fast"] = _check_stage(root, where, timeout)

    def read_all():
        ds = open_dataset(root)
        h = hashlib.sha256()
        for ep in range(len(ds)):
            for key, value in sorted(ds.episode(ep).items()):
                h.update(key.encode())
                h.update(value.numpy().tobytes() if hasattr(value, "numpy") else str(value).encode())
        return f"{len(ds)} episodes, {ds.num_frames} frames", h.hexdigest()

    def sample_all():
        ds = TactileChunkDataset(root, chunk=4, history=2, stride=2, image_size=(16, 16),
                                 val_fraction=0.0, cache_dir=cache)
        n, h = 0, hashlib.sha256()
        for batch in make_dataloader(ds, batch_size=8, shuffle=False):
            for key in ("observation", "vla_action"):
                assert all(v.isfinite().all() for v in batch[key].values(True, True)
                           if v.is_floating_point()), key
            for key in sorted(batch.keys(True, True), key=str):
                value = batch.get(key)
                h.update(str(key).encode())
                h.update(value.numpy().tobytes() if hasattr(value, "numpy") else str(value.tolist()).encode())
            n += batch.batch_size[0]
        return f"{n} samples", h.hexdigest()

    for stage, fn in (("reader", read_all), ("sampler", sample_all)):
        res = _run_stage(fn, root, where, timeout)
        if "value" in res:
            res["message"], res["digest"] = res.pop("value")
            if clean_digests is not None and res["digest"] == clean_digests[stage]:
                res["verdict"] = "harmless"  # bytes changed, what is read did not
        out[stage] = res
    if out["check"]["verdict"] == "accepted" and out["reader"]["verdict"] == "harmless":
        out["check"]["verdict"] = "harmless"
    return out


def _case(name: str, version: str) -> _corruptions.Case:
    """A case by name (what a child receives: the catalogue's functions do not pickle)."""
    if name == f"clean_{version}":
        return _clean_case(version)
    return next(c for c in _corruptions.CASES if c.name == name)


def _child(conn, case, version: str, clean: Path, work: Path, seed: int, index: int,
           timeout: int, clean_digests: dict | None) -> None:
    import av

    case = _case(case, version) if isinstance(case, str) else case

    av.logging.set_level(av.logging.PANIC)  # garbled files make ffmpeg chatty
    logging.getLogger("ttp_rl").setLevel(logging.ERROR)
    root = work / case.name / "ds"
    shutil.copytree(clean, root)
    try:
        try:
            where = case.apply(root, np.random.default_rng([seed, index]))
        except Exception as err:  # noqa: BLE001 -- a broken case, reported by the parent
            conn.send({"error": f"{type(err).__name__}: {err}"})
            return
        conn.send(_stages(root, where, work / case.name / "cache", timeout, clean_digests))
    finally:
        shutil.rmtree(work / case.name, ignore_errors=True)


def run_case(case, clean: Path, work: Path, *, seed: int, index: int, timeout: int,
             clean_digests: dict | None = None) -> dict:
    """The three stages' results for one case, in a child process (killed after 3 timeouts).

    ``clean_digests``: the reader's and the sampler's digests of the clean dataset; a stage that
    accepts a corrupted copy and reads exactly those is ``harmless`` (the bytes changed were
    ones nothing reads, e.g. a parquet footer's statistics), anything else it accepts fails."""
    # forkserver: a child forked from a clean server process. A fork of the caller itself can
    # deadlock when the caller holds threads (a test suite's encoders, torch's pools): seen here
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["torch", "ttp_rl.data.check", "ttp_rl.data.samples"])
    recv, send = ctx.Pipe(duplex=False)
    # the catalogue's cases go by name; another case (a test's own) must pickle
    known = case.name == f"clean_{case.version}" or any(c is case for c in _corruptions.CASES)
    proc = ctx.Process(target=_child, args=(send, case.name if known else case, case.version,
                                            clean, work, seed, index, timeout, clean_digests))
    proc.start()
    send.close()
    if recv.poll(3 * timeout + 30):
        result = recv.recv()
    else:
        proc.kill()
        result = {s: {"verdict": "hang", "message": "the child never answered"} for s in STAGES}
    proc.join()
    return result


def _clean_case(version: str) -> _corruptions.Case:
    return _corruptions.Case(f"clean_{version}", version, lambda root, rng: _corruptions.Where(("",)), quick=True)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the CI subset of the catalogue")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="*", default=None, help="run only these cases")
    parser.add_argument("--timeout", type=int, default=60, help="seconds per stage")
    args = parser.parse_args(argv)
    cases = [c for c in _corruptions.CASES if (c.quick or not args.quick)
             and (args.only is None or c.name in args.only)]
    names = [c.name for c in _corruptions.CASES]
    assert len(set(names)) == len(names), "case names must be distinct"
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="soak_data_") as tmp:
        work = Path(tmp)
        clean = {v: sd.write_clean(work / f"clean-{v}", version=v) for v in ("v3.0", "v2.1")}
        clean_ok, digests = {}, {}
        for v in clean:
            res = run_case(_clean_case(v), clean[v], work, seed=args.seed, index=0, timeout=args.timeout)
            ok = "error" not in res and res["check_fast"] == "accepted" and all(
                res[s]["verdict"] == "accepted" for s in STAGES)
            clean_ok[v] = ok
            digests[v] = {s: res[s].get("digest") for s in ("reader", "sampler")} if ok else None
            print(f"clean {v}: {'accepted' if ok else 'NOT ACCEPTED: ' + json.dumps(res)}", flush=True)
        by_case, failures = {}, []
        for i, case in enumerate(cases, 1):
            res = run_case(case, clean[case.version], work, seed=args.seed, index=i,
                           timeout=args.timeout,
                           clean_digests=digests[case.version] if case.garble else None)
            if "error" in res:
                failures.append(f"{case.name}: the corruption itself failed: {res['error']}")
                by_case[case.name] = {"error": res["error"]}
                continue
            row = {s: res[s]["verdict"] for s in STAGES}
            row["check_fast"] = res["check_fast"]
            for s in STAGES:  # paths relative to the dataset copy, as the JSON line shows them
                res[s]["message"] = res[s]["message"].replace(f"{work / case.name / 'ds'}/", "")
            row["message"] = (res["reader"]["message"] or res["check"]["message"])[:200]
            harmless = all(res[s]["verdict"] == "harmless" for s in STAGES)
            for s in STAGES:
                if res[s]["verdict"] != "rejected" and not harmless:
                    failures.append(f"{case.name}/{s}: {res[s]['verdict']}"
                                    f"{' (' + res[s]['why'] + ')' if res[s].get('why') else ''}: "
                                    f"{res[s].get('type', '')} {res[s]['message'][:300]}")
                    row[f"{s}_message"] = res[s]["message"][:300]
            by_case[case.name] = row
            print(f"{case.name:32s} check={row['check']:9s} reader={row['reader']:9s} "
                  f"sampler={row['sampler']:9s} | {row['message'][:150]}", flush=True)
    rejected = sum(all(r.get(s) == "rejected" for s in STAGES) for r in by_case.values())
    harmless = sum(all(r.get(s) == "harmless" for s in STAGES) for r in by_case.values())
    result = {
        "cases": len(cases),
        "rejected_cleanly": rejected,
        "harmless": harmless,
        "clean_accepted": clean_ok,
        "failures": failures,
        "by_case": by_case,
        "seed": args.seed,
        "quick": args.quick,
        "seconds": round(time.perf_counter() - t0, 1),
        "machine": cpu_info(),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    sys.exit(0 if not main()["failures"] else 1)
