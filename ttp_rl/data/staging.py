"""Staging folders: build a dataset (or cache) beside its final name, then rename it into place.

A folder that readers trust -- the embedded default dataset, cached demos, a frame cache -- is
written into a private sibling ``.<name>.tmp-<pid>`` and renamed (``os.replace``, atomic on
POSIX) only once complete, so a killed writer never leaves a half-written folder under the final
name. What a killed writer does leave is its staging folder; :func:`staging_dir` removes those of
processes that no longer run before it hands out a new one, so repeated kills do not fill the disk.

>>> tmp = staging_dir(final)          # doctest: +SKIP
>>> ...                               # write everything into tmp
>>> os.replace(tmp, final)            # doctest: +SKIP
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

__all__ = ["staging_dir", "stale_staging_dirs", "publish"]

log = logging.getLogger(__name__)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def stale_staging_dirs(final: str | os.PathLike) -> list[Path]:
    """Staging folders of ``final`` whose writer process is gone (killed, crashed)."""
    final = Path(final)
    prefix = f".{final.name}.tmp-"
    out = []
    if not final.parent.is_dir():
        return out
    for p in final.parent.iterdir():
        if not p.name.startswith(prefix):
            continue
        pid = p.name[len(prefix):]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            out.append(p)
    return sorted(out)


def staging_dir(final: str | os.PathLike) -> Path:
    """An empty private folder ``.<name>.tmp-<pid>`` beside ``final`` (created), after removing
    the staging folders that killed writers of ``final`` left behind."""
    final = Path(final)
    for p in stale_staging_dirs(final):
        log.info("removing %s, left by a writer that no longer runs", p)
        shutil.rmtree(p, ignore_errors=True)
    tmp = final.parent / f".{final.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    return tmp


def publish(tmp: str | os.PathLike, final: str | os.PathLike, *, marker: str) -> Path:
    """Rename the complete staging folder ``tmp`` to ``final``; when another process published
    ``final`` first (it holds ``marker``, e.g. ``meta/info.json``), drop ``tmp`` and use that
    copy. Returns ``final``."""
    tmp, final = Path(tmp), Path(final)
    try:
        os.rename(tmp, final)
    except OSError:
        if (final / marker).exists():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            raise
    return final
