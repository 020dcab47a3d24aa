"""Progress of long work: a bar on a terminal, a log line every few seconds everywhere else.

Every step of ttp_rl that can take more than a few seconds -- dataset generation, frame-cache
building, compilation, validation, training, demo collection, evaluation -- reports through
:class:`Progress`, so a run is never silent for long:

- on a terminal (stderr is a TTY) it is a tqdm bar, redrawn at least every ``interval_s`` even
  while one step is slow (elapsed time keeps moving);
- otherwise (CI, a pipe, a file) it writes an INFO log line when it starts, every ``interval_s``
  seconds while it runs (from a daemon thread, so a single long call -- a compilation, one slow
  validation batch -- still gets its line) and when it ends, e.g.::

      train: 120/600 steps (20%), 2.1 steps/s, ETA 3 min 48 s, loss=0.523
      compiling the training forward: 30 s (about 75 s on a cold cache)

``TTP_RL_PROGRESS=bar|log|off`` forces the mode (``auto``, the default, picks by the TTY);
``TTP_RL_PROGRESS_INTERVAL_S`` sets the interval (default :data:`INTERVAL_S`).

>>> from ttp_rl.progress import Progress
>>> with Progress("validation", total=4, unit="batch") as bar:   # doctest: +SKIP
...     for batch in batches:
...         ...
...         bar.update(1)
>>> with Progress("compiling the training forward", expected="about 75 s on a cold cache"):
...     ...                                                      # doctest: +SKIP
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time

__all__ = ["INTERVAL_S", "Progress", "format_seconds", "progress_mode"]

log = logging.getLogger(__name__)

#: seconds between two lines (log mode) or redraws (bar mode).
INTERVAL_S = 10.0
_MODES = ("auto", "bar", "log", "off")


def progress_mode() -> str:
    """``"bar"``, ``"log"`` or ``"off"``: ``TTP_RL_PROGRESS``, else a bar where stderr is a TTY."""
    mode = os.environ.get("TTP_RL_PROGRESS", "auto").strip().lower() or "auto"
    if mode not in _MODES:
        raise ValueError(f"TTP_RL_PROGRESS={mode!r}: expected one of {', '.join(_MODES)}")
    if mode == "auto":
        isatty = getattr(sys.stderr, "isatty", None)
        return "bar" if isatty is not None and isatty() else "log"
    return mode


def _interval() -> float:
    raw = os.environ.get("TTP_RL_PROGRESS_INTERVAL_S")
    if raw is None:
        return INTERVAL_S
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not value > 0:
        raise ValueError(f"TTP_RL_PROGRESS_INTERVAL_S={raw!r}: expected a positive number of seconds")
    return value


def _plural(unit: str) -> str:
    return unit + ("es" if unit.endswith(("s", "x", "ch", "sh")) else "s")


def format_seconds(seconds: float) -> str:
    """``7 s``, ``3 min 48 s``, ``1 h 02 min``."""
    s = int(round(max(seconds, 0.0)))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Progress:
    """A unit of long work: ``total`` steps (a bar with rate and ETA) or none (elapsed time).

    Args:
        desc: what is being done ("train", "validation at step 0", "collecting demos").

    Keyword Args:
        total: number of steps (None: an activity of unknown length).
        initial: steps already done (a resumed run).
        unit: the step's name ("step", "batch", "episode").
        expected: a hint shown beside the elapsed time ("about 75 s on a cold cache").
        interval_s: seconds between lines / redraws (default ``TTP_RL_PROGRESS_INTERVAL_S`` or
            :data:`INTERVAL_S`).
        mode: ``"bar"`` | ``"log"`` | ``"off"`` (default :func:`progress_mode`).
        logger: where log-mode lines go (default this module's logger).
    """

    def __init__(self, desc: str, *, total: int | None = None, initial: int = 0,
                 unit: str = "it", expected: str | None = None, interval_s: float | None = None,
                 mode: str | None = None, logger: logging.Logger | None = None) -> None:
        self.desc, self.total, self.unit, self.expected = desc, total, unit, expected
        self.n = self._n0 = int(initial)
        self.postfix: dict[str, str] = {}
        self._interval = _interval() if interval_s is None else float(interval_s)
        self._mode = progress_mode() if mode is None else mode
        self._log = logger or log
        self._t0 = time.perf_counter()
        self._t_first: float | None = None  # the first update: rates leave start-up out
        self._n_first = self.n
        self._closed = False
        self._stop = threading.Event()
        self._bar = None
        if self._mode == "bar":
            from tqdm.auto import tqdm

            self._bar = tqdm(total=total, initial=self.n, desc=desc, unit=unit, dynamic_ncols=True)
        elif self._mode == "log":
            self._log.info("%s: started%s", desc, self._extent())
        if self._mode != "off":
            self._thread = threading.Thread(target=self._beat, name=f"progress:{desc}", daemon=True)
            self._thread.start()

    def _extent(self) -> str:
        parts = []
        if self.total is not None:
            parts.append(f"{self.total} {_plural(self.unit)}" if self.total != 1 else f"1 {self.unit}")
        if self.expected:
            parts.append(self.expected)
        return f" ({', '.join(parts)})" if parts else ""

    # -- the caller's side --------------------------------------------------------------------
    def update(self, n: int = 1) -> None:
        """``n`` more steps are done."""
        if self._t_first is None:
            self._t_first, self._n_first = time.perf_counter(), self.n
        self.n += n
        if self._bar is not None:
            self._bar.update(n)

    def set_postfix(self, **values) -> None:
        """Figures shown after the count (``loss=0.52``); values are formatted with ``str``."""
        self.postfix = {k: str(v) for k, v in values.items()}
        if self._bar is not None:
            self._bar.set_postfix(self.postfix, refresh=False)

    def close(self) -> None:
        """End it: the bar closes / a last line gives the count and the time taken."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._bar is not None:
            self._bar.close()
        elif self._mode == "log":
            self._log.info("%s: done%s in %s%s", self.desc, self._count(final=True),
                           format_seconds(time.perf_counter() - self._t0), self._post())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is not None and self._mode == "log" and not self._closed:
            self._closed = True
            self._stop.set()
            self._log.info("%s: stopped by %s after %s", self.desc, exc[0].__name__,
                           format_seconds(time.perf_counter() - self._t0))
            return
        self.close()

    # -- the heartbeat ------------------------------------------------------------------------
    def _count(self, final: bool = False) -> str:
        if self.total is None:
            return f", {self.n} {_plural(self.unit)}" if self.n and final else ""
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        text = f"{self.n}/{self.total} {_plural(self.unit)}{pct}"
        return f", {text}" if final else text

    def _post(self) -> str:
        return "".join(f", {k}={v}" for k, v in self.postfix.items())

    def line(self) -> str:
        """The current state as one line (what log mode writes)."""
        now = time.perf_counter()
        elapsed = now - self._t0
        if self.total is None:
            hint = f" ({self.expected})" if self.expected else ""
            done = f", {self.n} {_plural(self.unit)} done" if self.n else ""
            return f"{self.desc}: {format_seconds(elapsed)}{hint}{done}{self._post()}"
        text = f"{self.desc}: {self._count()}"
        if self._t_first is not None and self.n > self._n_first and now > self._t_first:
            rate = (self.n - self._n_first) / (now - self._t_first)
            text += f", {rate:.3g} {_plural(self.unit)}/s"
            if self.total > self.n:
                text += f", ETA {format_seconds((self.total - self.n) / rate)}"
        else:
            text += f", {format_seconds(elapsed)} elapsed"
            if self.expected:
                text += f" ({self.expected})"
        return text + self._post()

    def _beat(self) -> None:
        while not self._stop.wait(self._interval):
            if self._bar is not None:
                self._bar.refresh()
            else:
                self._log.info("%s", self.line())
