"""Fixtures of the viewer tests: a small synthetic dataset, shared hand meshes, rrd read-back."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> Path:
    """Two right-hand episodes of ttp_rl's synthetic dataset, built once per session (the first
    seed from 3 whose episodes 0 and 1 the right hand alone performs)."""
    import numpy as np

    from ttp_rl.data.synthetic import main
    from ttp_rl.data.synthetic_tasks import sample_episode_spec

    seed = next(s for s in range(3, 200) if all(
        sample_episode_spec(np.random.default_rng([s, i])).side == "right" for i in (0, 1)))
    out = tmp_path_factory.mktemp("viz_data") / "synthetic"
    assert main(["--out", str(out), "--episodes", "2", "--seed", str(seed), "--workers", "1"]) == 0
    return out


@pytest.fixture(scope="session")
def hands():
    from ttp_rl.viz.hands import TactileHands

    return TactileHands()


def verify_rrd(path: Path) -> None:
    """``rerun rrd verify`` must accept the file."""
    rerun = VENV_BIN / "rerun"
    cmd = [str(rerun)] if rerun.exists() else [sys.executable, "-m", "rerun"]
    res = subprocess.run([*cmd, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


def read_steps(path: Path, timeline: str = "step") -> dict[str, set[int]]:
    """Read an rrd back through rerun's own API: entity path -> the timeline values it has.

    Static-only entities map to an empty set.
    """
    from rerun.chunk import RrdReader

    out: dict[str, set[int]] = {}
    for chunk in RrdReader(path).stream().collect().stream():
        steps = out.setdefault(chunk.entity_path, set())
        if timeline in chunk.timeline_names:
            batch = chunk.to_record_batch()
            steps.update(int(v) for v in batch.column(timeline).to_pylist())
    return out


def read_component(path: Path, entity: str, component: str) -> list[object]:
    """The logged values of ``component`` (e.g. ``"Mesh3D:vertex_colors"``) at ``entity``."""
    from rerun.chunk import RrdReader

    values = []
    for chunk in RrdReader(path).stream().collect().stream():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            if component in batch.schema.names:
                values += batch.column(component).to_pylist()
    return values


@pytest.fixture(scope="session")
def rrd():
    """The read-back helpers above, as a fixture (test modules cannot import this conftest)."""

    class _Rrd:
        verify = staticmethod(verify_rrd)
        steps = staticmethod(read_steps)
        component = staticmethod(read_component)

    return _Rrd
