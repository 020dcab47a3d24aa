"""The benchmark suite's cells (task x policy x training seed) and their on-disk cache.

A cell's result is written once, atomically, as ``<root>/<task>/<policy>[-seed<S>]/cell.json``
when it is complete; a cell without that file is computed (again) by :func:`run_cells`, a cell
with it never is. So a suite killed at any point resumes where it stopped: the finished cells are
read back and only the unfinished one (whose partial work, e.g. a post-training run directory,
lives in the same folder for its own resumption) and those after it are computed.

A cell is keyed by what shapes its result (:func:`cell_key`: the task, policy, seed and the
settings the caller passes, e.g. episodes and training steps); a cached cell whose key differs
is refused with both keys named instead of being mixed into a report of other settings.

Policies that are not trained (``expert``, ``expert_blind``: :data:`UNTRAINED`) have one cell per
task whatever the seeds: their episodes are the same for every training seed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

from ttp_rl.progress import Progress

__all__ = ["UNTRAINED", "Cell", "CellStore", "CellMismatch", "cell_key", "make_cells",
           "finished_records", "completeness", "code_revision", "run_cells"]

log = logging.getLogger(__name__)

#: policies evaluated as they are (no post-training): one cell per task.
UNTRAINED = ("expert", "expert_blind")


@dataclasses.dataclass(frozen=True)
class Cell:
    """One unit of the suite: a policy on a task (``seed``: the training seed; ``None`` for an
    untrained policy)."""

    task: str
    policy: str
    seed: int | None = None

    @property
    def name(self) -> str:
        """``"<task>/<policy>"`` or ``"<task>/<policy>-seed<S>"`` (its folder under the root)."""
        tail = "" if self.seed is None else f"-seed{self.seed}"
        return f"{self.task}/{self.policy}{tail}"


class CellMismatch(RuntimeError):
    """A cached cell was computed with other settings than the suite's."""


def cell_key(cell: Cell, settings: Mapping) -> str:
    """A short hash of the cell and the settings that shape its result (JSON-able)."""
    blob = json.dumps({"cell": dataclasses.asdict(cell), "settings": settings}, sort_keys=True,
                      default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def make_cells(tasks: Sequence[str], policies: Sequence[str],
               seeds: Sequence[int]) -> list[Cell]:
    """Task-major cells: per task, the untrained policies once, each trained one per seed."""
    if not tasks or not policies or not seeds:
        raise ValueError(f"the suite needs tasks, policies and seeds; got tasks={list(tasks)}, "
                         f"policies={list(policies)}, seeds={list(seeds)}")
    if len(set(policies)) != len(policies) or len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks and policies must not repeat: tasks={list(tasks)}, "
                         f"policies={list(policies)}")
    cells = []
    for task in tasks:
        for policy in policies:
            if policy in UNTRAINED:
                cells.append(Cell(task, policy))
            else:
                cells.extend(Cell(task, policy, int(s)) for s in seeds)
    return cells


def code_revision() -> dict:
    """``{"revision", "dirty"}`` of the git checkout ttp_rl runs from (``None`` outside one):
    recorded with every cell, not part of its key, so a report can say what code made it."""
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--", "."],
                               capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip() != ""
    except (OSError, subprocess.SubprocessError):
        return {"revision": None, "dirty": None}
    return {"revision": rev, "dirty": dirty}


class CellStore:
    """The suite's cells under ``root`` (see the module docstring)."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    def folder(self, cell: Cell) -> Path:
        """The cell's folder (its partial work may live there too)."""
        return self.root / cell.name

    def _path(self, cell: Cell) -> Path:
        return self.folder(cell) / "cell.json"

    def done(self, cell: Cell) -> bool:
        return self._path(cell).exists()

    def load(self, cell: Cell, key: str | None = None) -> dict:
        """The finished cell's record (``CellMismatch`` when ``key`` differs from its own)."""
        path = self._path(cell)
        try:
            record = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise CellMismatch(f"{path}: cannot read the cached cell ({err}); delete it to "
                               f"recompute the cell") from None
        if key is not None and record.get("key") != key:
            raise CellMismatch(f"{path}: cached with settings key {record.get('key')!r}, the "
                               f"suite's is {key!r} (other episodes, steps, init or task revision); use another "
                               f"suite directory or delete the cell to recompute it")
        return record

    def save(self, cell: Cell, *, key: str, result: Mapping, wall_s: float) -> dict:
        """Write the cell's record atomically (the last act of computing it)."""
        record = {"task": cell.task, "policy": cell.policy, "seed": cell.seed, "key": key,
                  "wall_s": float(wall_s), "code": code_revision(), "result": dict(result)}
        path = self._path(cell)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp-{os.getpid()}")
        tmp.write_text(json.dumps(record, indent=2) + "\n")
        os.replace(tmp, path)
        return record


def finished_records(cells: Iterable[Cell], *, store: CellStore,
                     settings: Callable[[Cell], Mapping]) -> tuple[list[dict], list[Cell]]:
    """The records of the cells ``store`` has finished (in ``cells``' order; a cell cached with
    other settings is refused, :class:`CellMismatch`) and the cells not finished yet: what a
    report of the work so far is built from, computing nothing."""
    cells = list(cells)
    done = [c for c in cells if store.done(c)]
    records = [store.load(c, cell_key(c, settings(c))) for c in done]
    return records, [c for c in cells if c not in done]


def completeness(cells: Sequence[Cell], missing: Sequence[Cell]) -> dict:
    """``{"total", "finished", "missing": [cell names]}``, recorded in a report's settings."""
    return {"total": len(cells), "finished": len(cells) - len(missing),
            "missing": [c.name for c in missing]}


def run_cells(cells: Iterable[Cell], *, store: CellStore,
              compute: Callable[[Cell, Path], Mapping], settings: Callable[[Cell], Mapping],
              progress_mode: str | None = None, desc: str = "suite") -> list[dict]:
    """Every cell's record, computing (``compute(cell, folder)`` -> a JSON-able result) only the
    cells ``store`` has not finished; a progress bar counts cells and estimates the time left
    from the cells computed in this run."""
    cells = list(cells)
    keys = {c: cell_key(c, settings(c)) for c in cells}
    cached = [c for c in cells if store.done(c)]
    records = {c: store.load(c, keys[c]) for c in cached}  # refuse mismatches before any work
    if cached:
        log.info("%d of %d cells already finished in %s: not recomputed", len(cached), len(cells),
                 store.root)
    bar = Progress(desc, total=len(cells), initial=len(cached), unit="cell",
                   mode=progress_mode)
    try:
        for cell in cells:
            if cell in records:
                continue
            bar.set_postfix(cell=cell.name)
            t0 = time.perf_counter()
            result = compute(cell, store.folder(cell))
            records[cell] = store.save(cell, key=keys[cell], result=result,
                                       wall_s=time.perf_counter() - t0)
            bar.update(1)
    finally:
        bar.close()
    return [records[c] for c in cells]
