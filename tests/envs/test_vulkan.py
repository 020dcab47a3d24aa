"""Vulkan / asset set-up errors (no simulator: run in fresh processes)."""

import os
import subprocess
import sys

import pytest

from ttp_rl.envs.vulkan import MissingAssetError, check_assets, private_icd_path


def _run(code: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )


def test_missing_vulkan_says_how_to_install(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES")}
    env["TTP_RL_CACHE"] = str(tmp_path)  # no private ICD there
    code = (
        "from ttp_rl.envs.vulkan import ensure_vulkan, VulkanUnavailableError\n"
        "try:\n    ensure_vulkan()\nexcept VulkanUnavailableError as e:\n    print('ERR', e)\n"
    )
    out = _run(code, env)
    assert "ERR" in out.stdout and "scripts/install_vulkan.sh" in out.stdout, out.stderr


def test_bad_preset_icd_is_named(tmp_path):
    env = dict(os.environ, VK_ICD_FILENAMES=str(tmp_path / "nope.json"))
    code = (
        "from ttp_rl.envs.vulkan import ensure_vulkan, VulkanUnavailableError\n"
        "try:\n    ensure_vulkan()\nexcept VulkanUnavailableError as e:\n    print('ERR', e)\n"
    )
    out = _run(code, env)
    assert "nope.json" in out.stdout and "install_vulkan.sh" in out.stdout, out.stderr


@pytest.mark.sim
def test_private_icd_works_in_a_fresh_process():
    if not private_icd_path().exists():
        pytest.skip("run `bash scripts/install_vulkan.sh` first")
    env = {k: v for k, v in os.environ.items() if k not in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES")}
    env.pop("LD_LIBRARY_PATH", None)
    code = (
        "from ttp_rl.envs.vulkan import import_sapien\n"
        "sapien = import_sapien()\n"
        "sapien.Scene()\n"
        "print('OK')\n"
    )
    out = _run(code, env)
    assert "OK" in out.stdout, out.stderr[-2000:]


def test_missing_asset_message(tmp_path):
    with pytest.raises(MissingAssetError, match="robot.urdf") as err:
        check_assets(tmp_path / "robot.urdf", what="TactilePlugIn-v1")
    assert "mani-skill" in str(err.value)
