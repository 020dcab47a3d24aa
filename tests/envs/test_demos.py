"""Expert demonstrations: Collector episodes written as a LeRobot dataset (simulator)."""

import importlib.util
import json
from pathlib import Path

import pytest

from ttp_rl import keys

pytestmark = pytest.mark.sim

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "collect_plugin_demos.py"


def _script():
    spec = importlib.util.spec_from_file_location("collect_plugin_demos", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_collect_episodes_state():
    from ttp_rl.envs.demos import collect_episodes
    from ttp_rl.envs.experts.plug_in import PlugInExpert

    eps = collect_episodes(lambda: PlugInExpert(seed=0), episodes=1, seed=16)
    ep = eps[0]
    t = ep.shape[0]
    assert ep.get(keys.ACTION_KEY).shape == (t, keys.ACTION_DIM)
    assert ep.get(keys.TACTILE_KEY).shape == (t, keys.NUM_HANDS, keys.NUM_TAXELS)
    assert bool(ep.get((keys.ENV_INFO_KEY, "success"))[-1])
    assert ep.get(keys.TACTILE_KEY)[1:, 1].sum() > 0  # the grasp is felt


def test_write_state_dataset(tmp_path):
    root = _script().main(
        ["--out", str(tmp_path / "ds"), "--episodes", "1", "--seed", "16", "--no-camera"]
    )
    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1 and info["fps"] == 20
    assert info["robot_type"] == "franka_gripper" or "franka_gripper" in json.dumps(info)


@pytest.mark.slow
def test_write_camera_dataset(tmp_path):
    root = _script().main(["--out", str(tmp_path / "ds"), "--episodes", "1", "--seed", "16"])
    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1
    assert info["features"]["observation.images.base_camera"]["shape"] == [128, 128, 3]
