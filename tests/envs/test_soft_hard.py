"""SoftHard-v1: look-alike objects, the scripted expert sorting them by touch, and the same expert
with its touch zeroed sorting every object as soft (simulator)."""

import pytest

from ttp_rl import keys

pytestmark = pytest.mark.sim


def _episodes(n: int, *, blind: bool, env_id: str = "SoftHard-v1", seed: int = 100):
    from ttp_rl.envs.evaluate import TouchZeroed
    from ttp_rl.envs.experts.soft_hard import SoftHardExpert
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env(env_id, history_length=0, max_episode_steps=120)
    expert = SoftHardExpert()
    policy = TouchZeroed(expert) if blind else expert
    env.set_seed(seed)
    rows = []
    try:
        for _ in range(n):
            td = env.reset()
            ms = env.base_env.ms_env
            truth = {"soft": ms.soft, "height": ms.obj_height, "half": ms.obj_half}
            for _ in range(120):
                out = env.step(policy(td))
                td = env.step_mdp(out)
                if bool(out["next", "done"]):
                    break
            info = out["next", keys.ENV_INFO_KEY]
            rows.append({**truth, "decided": expert.state_["decided"][0],
                         "success": bool(info["success"]), "fail": bool(info["fail"])})
    finally:
        env.close()
    return rows


def test_the_expert_sorts_by_touch_and_fails_without_it():
    seeing = _episodes(4, blind=False)
    assert {r["soft"] for r in seeing} == {True, False}  # both kinds among these seeds
    assert all(r["decided"] == ("soft" if r["soft"] else "hard") for r in seeing), seeing
    assert sum(r["success"] for r in seeing) >= 3, seeing
    blind = _episodes(4, blind=True)
    assert all(r["decided"] == "soft" for r in blind)  # it never feels the hard object
    assert not any(r["success"] for r in blind if not r["soft"]), blind


def test_soft_and_hard_look_alike():
    """Soft and hard objects share the shape, the size range and the colour: what is drawn per
    episode does not depend on the stiffness."""
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env("SoftHard-v1", history_length=0)
    try:
        env.set_seed(3)
        seen = []
        for _ in range(8):
            env.reset()
            ms = env.base_env.ms_env
            colors = {tuple(round(c, 3) for c in part.material.base_color)
                      for link in ms.obj.links for comp in link._objs[0].entity.components
                      if hasattr(comp, "render_shapes")
                      for shape in comp.render_shapes for part in getattr(shape, "parts", [shape])}
            assert colors  # the object's render shapes were found
            seen.append((ms.soft, ms.obj_height, ms.obj_half, frozenset(colors)))
            assert abs(float(ms.obj.qpos[0, 0])) < 1e-4  # at the top of its stroke either way
    finally:
        env.close()
    assert {s for s, *_ in seen} == {True, False}
    assert len({c for *_, c in seen}) == 1  # one colour for all
    lo, hi = 0.04, 0.06
    assert all(lo <= h <= hi for _, h, _, _ in seen)
