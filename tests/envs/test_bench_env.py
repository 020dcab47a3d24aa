"""benchmarks/bench_env.py runs and prints its JSON summary last (simulator, short)."""

import importlib.util
import json
from pathlib import Path

import pytest

pytestmark = [pytest.mark.sim, pytest.mark.slow]

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_env.py"


def test_bench_env_prints_the_summary_last(capsys):
    spec = importlib.util.spec_from_file_location("bench_env", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    result = bench.main(["--steps", "30", "--repeats", "1", "--no-camera"])
    assert result["soft_hard"]["tactile_steps_per_s"] > 0 and result["soft_hard"]["ratio"] > 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(last) == result
    for key in (
        "plugcharger_steps_per_s",
        "tactile_plugin_steps_per_s",
        "ratio",
        "sensor_us_per_step",
        "wrapper_us_per_step",
    ):
        assert result[key] > 0, key
    assert result["ratio"] == pytest.approx(
        result["tactile_plugin_steps_per_s"] / result["plugcharger_steps_per_s"], rel=0.01
    )
