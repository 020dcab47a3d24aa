"""The install script's checks that run before it installs anything."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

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



@pytest.mark.sim
def test_the_hand_blowup_probe_caps_the_hand_targets_change():
    """scripts/probe_hand_blowup.py: the noisy expert's hand targets move at most the cap a
    step, and the probe reports each cap on the same episodes (a 1-episode run)."""
    import torch

    sys.path.insert(0, str(ROOT / "scripts"))
    import probe_hand_blowup as probe

    from ttp_rl import keys
    from ttp_rl.envs.tasks import get_task
    from ttp_rl.envs.transforms import make_tactile_env

    spec = get_task("SoftHard")
    env = make_tactile_env(spec.env_id, history_length=0, max_episode_steps=20)
    policy = probe.noisy_expert(spec, sigma=0.3, cap=0.05, seed=0)
    td, hands = env.reset(), []
    for _ in range(6):
        td = policy(td)
        hands.append(td.get(keys.ACTION_KEY)[probe.HAND_DIMS].clone())  # [6]
        td = env.step(td)["next"]
    env.close()
    change = (torch.stack(hands[1:]) - torch.stack(hands[:-1])).abs()  # [5, 6]
    assert 0.0 < change.max() <= 0.05 + 1e-6
    out = probe.main(["SoftHard", "--episodes", "1", "--max-steps", "8", "--caps", "none,0.05"])
    assert set(out["caps"]) == {"None", "0.05"}
    assert all(c["physics_unstable"] in (0, 1) for c in out["caps"].values())


@pytest.mark.sim
def test_the_hand_blowup_probe_damps_the_mimic_tendons():
    """--tendon-damping: every fixed tendon SAPIEN builds for the Inspire hand gets the damping
    (and 'none' builds them as SAPIEN does)."""
    import sapien

    sys.path.insert(0, str(ROOT / "scripts"))
    import probe_hand_blowup as probe

    from ttp_rl.envs.tasks import get_task
    from ttp_rl.envs.transforms import make_tactile_env

    cls = sapien.physx.PhysxArticulation
    true = getattr(cls, "_ttp_original_create_fixed_tendon", cls.create_fixed_tendon)
    seen = []

    def spy(self, *a, **k):
        seen.append(k.get("damping", 0.0))
        return true(self, *a, **k)

    cls._ttp_original_create_fixed_tendon = spy
    try:
        for damping, want in ((7.0, 7.0), (None, 0.0)):
            seen.clear()
            probe._damped_tendons(damping)
            env = make_tactile_env(get_task("SoftHard").env_id, history_length=0,
                                   max_episode_steps=5)
            env.reset()
            env.close()
            assert seen and all(d == want for d in seen), (damping, seen)
    finally:
        cls._ttp_original_create_fixed_tendon = true
        probe._damped_tendons(None)
