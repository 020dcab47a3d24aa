"""The install script's checks that run before it installs anything."""

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_setup_refuses_a_fresh_install_without_disk_space(tmp_path):
    venv = tmp_path / "not-yet" / "venv"
    env = dict(os.environ, TTP_RL_VENV=str(venv), TTP_RL_SETUP_NEED_GIB=str(10**9))
    run = subprocess.run(
        ["bash", str(ROOT / "scripts" / "setup.sh")], env=env, capture_output=True, text=True
    )
    assert run.returncode == 1, run.stderr
    assert f"free on the file system of {tmp_path}" in run.stderr
    assert f"needs about {10**9} GiB" in run.stderr
    assert "TTP_RL_VENV" in run.stderr
    assert not venv.parent.exists()  # it failed before creating anything
