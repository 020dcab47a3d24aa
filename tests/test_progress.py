"""ttp_rl.progress: log lines at the start, every interval while work runs (also inside one long
call), and at the end; the bar and off modes; bad settings named."""

import logging
import time

import pytest

from ttp_rl.progress import Progress, format_seconds, progress_mode


def _messages(caplog):
    return [r.getMessage() for r in caplog.records if r.name == "ttp_rl.progress"]


def test_log_mode_beats_during_one_long_call(caplog):
    caplog.set_level(logging.INFO, logger="ttp_rl.progress")
    with Progress("compiling", expected="about 75 s on a cold cache", interval_s=0.1,
                  mode="log"):
        time.sleep(0.55)  # one call that reports nothing itself
    lines = _messages(caplog)
    assert lines[0] == "compiling: started (about 75 s on a cold cache)"
    beats = [m for m in lines[1:-1] if m.startswith("compiling: 0 s (about 75 s")]
    assert len(beats) >= 3, lines
    assert lines[-1].startswith("compiling: done in ")


def test_counted_work_reports_rate_eta_and_postfix(caplog):
    caplog.set_level(logging.INFO, logger="ttp_rl.progress")
    bar = Progress("train", total=10, initial=2, unit="step", interval_s=60, mode="log")
    bar.update(1)
    time.sleep(0.05)
    bar.update(3)
    bar.set_postfix(loss="0.523")
    line = bar.line()
    assert line.startswith("train: 6/10 steps (60%), ")
    assert "steps/s, ETA " in line and line.endswith(", loss=0.523")
    bar.close()
    bar.close()  # idempotent
    start, done = _messages(caplog)  # the 60 s interval never came
    assert start == "train: started (10 steps)"
    assert done.startswith("train: done, 6/10 steps (60%) in ") and done.endswith("loss=0.523")
    bar._thread.join(1)
    assert not bar._thread.is_alive()


def test_an_error_inside_ends_the_report(caplog):
    caplog.set_level(logging.INFO, logger="ttp_rl.progress")
    with pytest.raises(KeyError):
        with Progress("validation", total=4, unit="batch", interval_s=0.05, mode="log") as bar:
            raise KeyError("x")
    bar._thread.join(1)
    assert not bar._thread.is_alive()
    assert _messages(caplog)[-1].startswith("validation: stopped by KeyError after ")


def test_off_mode_is_silent_and_settings_are_checked(caplog, monkeypatch):
    caplog.set_level(logging.INFO, logger="ttp_rl.progress")
    with Progress("x", total=3, mode="off", interval_s=0.01) as bar:
        bar.update(3)
        time.sleep(0.05)
    assert _messages(caplog) == []
    monkeypatch.setenv("TTP_RL_PROGRESS", "loud")
    with pytest.raises(ValueError, match="TTP_RL_PROGRESS='loud': expected one of auto, bar"):
        progress_mode()
    monkeypatch.setenv("TTP_RL_PROGRESS", "log")
    assert progress_mode() == "log"
    monkeypatch.setenv("TTP_RL_PROGRESS_INTERVAL_S", "0")
    with pytest.raises(ValueError, match="TTP_RL_PROGRESS_INTERVAL_S='0'"):
        Progress("x")


def test_bar_mode_logs_nothing_and_redraws(caplog, capsys):
    caplog.set_level(logging.INFO, logger="ttp_rl.progress")
    with Progress("train", total=5, unit="step", mode="bar", interval_s=0.05) as bar:
        bar.update(2)
        time.sleep(0.2)
    assert _messages(caplog) == []
    assert "train:" in capsys.readouterr().err


def test_format_seconds():
    assert [format_seconds(s) for s in (0.4, 59, 228, 3720)] == ["0 s", "59 s", "3 min 48 s",
                                                                "1 h 02 min"]
