"""VaseWiping-v1: marks come off under a press inside the force band and not below it, presses
above it are violations (and knock the vase over past the break force), removed marks vanish,
the scripted expert wipes the vase with its touch and not with it zeroed, bad keyword arguments
raise (simulator)."""

import math

import numpy as np
import pytest
import torch

from ttp_rl import keys

pytestmark = pytest.mark.sim


def _make(**kwargs):
    from ttp_rl.envs.vulkan import import_sapien

    import_sapien()
    import gymnasium as gym

    import ttp_rl.envs.tasks.vase_wiping  # noqa: F401

    return gym.make("VaseWiping-v1", num_envs=1, obs_mode="state", control_mode="pd_ee_pose",
                    sim_backend="physx_cpu", render_backend="cpu", reward_mode="none", **kwargs)


def _press(env, depths, steps_each=3, y=0.0):
    """Hold the sponge over the vase's axis at ``y`` and step its target down through ``depths``
    (m below the sponge face's contact height); per control step ``(force, removed_now,
    band_violation, counts)`` from the task's info and the arrays."""
    from ttp_rl.envs.experts.vase_wiping import SPONGE_FROM_TCP

    ms = env.unwrapped
    sx, sy, sz = SPONGE_FROM_TCP
    x, yy = ms.vase_xy[0] - sx, ms.vase_xy[1] + y - sy
    top = ms.surface_z(ms.vase_xy[0], ms.vase_xy[1] + y) - sz  # the tcp's height at contact

    def act(z):
        a = np.zeros(12, np.float32)
        a[:3], a[3:6] = [x + 0.615, yy, z], [math.pi, -0.19, 0.0]
        return torch.tensor(a)[None]

    for _ in range(25):
        env.step(act(top + 0.02))
    rows = []
    for d in depths:
        for _ in range(steps_each):
            _, _, _, _, info = env.step(act(top - d))
            counts = float(ms.tactile_sensors["inspire_right"].field_np[0].sum())
            rows.append((float(info["press_force"]), int(info["removed_now"]),
                         bool(info["band_violation"]), counts))
            if bool(info["fail"]):
                return rows
    return rows


def test_marks_come_off_inside_the_band_violations_above_it_and_the_vase_breaks():
    env = _make()
    try:
        ms = env.unwrapped
        env.reset(seed=3)
        low, high = ms.force_band
        rows = _press(env, np.arange(-0.004, 0.030, 0.001))
        forces = np.array([r[0] for r in rows])
        removed = np.array([r[1] for r in rows])
        violating = np.array([r[2] for r in rows])
        counts = np.array([r[3] for r in rows])
        assert forces.max() > ms.break_force  # the sweep went through the band and past it
        first_in_band = int(np.argmax(forces >= low))
        assert removed[:first_in_band].sum() == 0  # nothing came off below the band
        assert removed.sum() >= 1  # the covered mark(s) came off
        for t in np.flatnonzero(removed):  # each removal after dwell_steps in-band steps
            window = forces[t - ms.dwell_steps + 1: t + 1]
            assert ((window >= low) & (window <= high)).all(), (t, window)
        assert (violating == (forces > high)).all()  # a violation exactly above the band
        info = ms.evaluate()
        assert int(info["violations"]) == int(violating.sum()) > 0
        assert bool(info["fail"]) and bool(info["broken"])  # knocked over past break_force
        kinds = {e["kind"] for e in ms.marks.events}
        assert {"removed", "band_violation", "break"} <= kinds
        # the arrays read the press: the counts rise with the force while in the band
        in_band = (forces > low) & (forces < high)
        assert np.corrcoef(forces[in_band], counts[in_band])[0, 1] > 0.9
        # removed marks are hidden, the others where they were
        for i, actor in enumerate(ms.mark_actors):
            z = float(actor.pose.p[0, 2])
            assert (z < -1.0) == bool(ms.marks.removed[i]), (i, z)
    finally:
        env.close()


def test_a_press_below_the_band_removes_nothing():
    env = _make(force_band=(12.0, 20.0))
    try:
        ms = env.unwrapped
        env.reset(seed=3)
        rows = _press(env, [0.003] * 4)  # ~7 N, held for 12 steps over the middle mark
        forces = [r[0] for r in rows]
        assert 2.0 < min(forces[-6:]) and max(forces[-6:]) < 12.0, forces
        assert sum(r[1] for r in rows) == 0 and not ms.marks.removed.any()
        rows = _press(env, [0.010] * 3)  # ~15 N: inside this band
        assert any(12.0 <= r[0] <= 20.0 for r in rows), rows
        assert ms.marks.removed.any()
    finally:
        env.close()


def _episodes(n: int, *, blind: bool, seed: int = 100):
    from ttp_rl.envs.evaluate import TouchZeroed
    from ttp_rl.envs.experts.vase_wiping import VaseWipingExpert
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env("VaseWiping-v1", history_length=0, max_episode_steps=120)
    expert = VaseWipingExpert()
    policy = TouchZeroed(expert) if blind else expert
    env.set_seed(seed)
    rows = []
    try:
        for _ in range(n):
            td = env.reset()
            for _ in range(120):
                out = env.step(policy(td))
                td = env.step_mdp(out)
                if bool(out["next", "done"]):
                    break
            info = out["next", keys.ENV_INFO_KEY]
            rows.append({k: float(info[k]) for k in ("success", "share_removed", "violations",
                                                     "peak_force", "surface_dz")})
    finally:
        env.close()
    return rows


def test_the_expert_wipes_with_touch_and_not_without():
    seeing = _episodes(2, blind=False)
    assert all(r["success"] == 1.0 and r["share_removed"] == 1.0 for r in seeing), seeing
    assert any(abs(r["surface_dz"]) > 0.005 for r in seeing)  # not the nominal vase
    blind = _episodes(2, blind=True)
    assert not any(r["success"] for r in blind), blind
    assert all(r["share_removed"] <= 0.2 and r["violations"] > 0 for r in blind), blind


@pytest.mark.parametrize("kwargs, match", [
    ({"force_band": (10.0, 4.0)}, "force_band must be a range"),
    ({"force_band": (4.0, 40.0)}, "high < break_force"),
    ({"radius": (0.08, 0.05)}, "radius must be a range"),
    ({"shapes": ("sphere",)}, "shapes must be a non-empty subset"),
    ({"taper": 0.0}, "taper must be in"),
    ({"dwell_steps": 0}, "dwell_steps must be >= 1"),
    ({"position_noise": -0.01}, "position_noise must be >= 0"),
    ({"conform": 0.05}, "conform must be in"),
    ({"camera_eye": (0.0, 1.0)}, "camera_eye must be 3 finite"),
])
def test_bad_keyword_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _make(**kwargs)


def test_the_declaration():
    from ttp_rl.envs.tasks import get_task

    spec = get_task("VaseWiping")
    assert len(spec.instruction.encode()) <= 61
    assert spec.splits == {"id": "VaseWiping-v1", "ood": "VaseWipingOOD-v1"}
    assert spec.category == "contact-rich & fragile" and spec.paper_task == "VaseWiping"
