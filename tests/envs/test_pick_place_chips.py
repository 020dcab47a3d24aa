"""PickPlaceChips-v1: the chip breaks exactly when the hand's filtered pinch force passes its
break force; the scripted expert pinches it below that and places it, the same expert with its
touch zeroed crushes it (simulator)."""

import pytest

from ttp_rl import keys

pytestmark = pytest.mark.sim


def _episode(*, blind: bool, seed: int, env_id: str = "PickPlaceChips-v1", steps: int = 200,
             **env_kwargs) -> dict:
    from ttp_rl.envs.evaluate import TouchZeroed
    from ttp_rl.envs.experts.pick_place_chips import PickPlaceChipsExpert
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env(env_id, history_length=0, max_episode_steps=steps,
                           env_kwargs=env_kwargs or None)
    expert = PickPlaceChipsExpert()
    policy = TouchZeroed(expert) if blind else expert
    env.set_seed(seed)
    trace, counts = [], []
    try:
        td = env.reset()
        ms = env.base_env.ms_env
        drawn = {"break_force": ms.break_force, "thickness": ms.chip_thickness}
        for _ in range(steps):
            out = env.step(policy(td))
            td = env.step_mdp(out)
            info = out["next", keys.ENV_INFO_KEY]
            trace.append(float(info["chip_force"]))
            counts.append(float(out["next", "observation", "tactile_native",
                                   "inspire_right"].sum()))
            if bool(out["next", "done"]):
                break
    finally:
        env.close()
    return {**drawn, "trace": trace, "counts": counts, "felt": expert.state_["felt"][0],
            **{k: info[k].item() for k in ("success", "broken", "break_step", "lifted",
                                           "peak_chip_force", "on_plate")}}


def test_the_chip_breaks_when_the_filtered_force_passes_the_break_force_and_not_below():
    out = _episode(blind=True, seed=101, steps=120, break_force=(6.0, 6.0))
    assert out["break_force"] == pytest.approx(6.0)
    assert out["broken"], out["peak_chip_force"]
    k = out["break_step"] - 1  # break_step counts control steps from 1
    assert all(f <= 6.0 for f in out["trace"][:k]), out["trace"][: k + 1]
    assert out["trace"][k] > 6.0
    assert min(out["trace"][:5]) < 0.1  # the resting chip: no hand force on it


def test_the_expert_pinches_below_the_break_and_places_the_chip_blind_it_crushes_it():
    seeing = _episode(blind=False, seed=100)
    assert seeing["felt"] and seeing["lifted"] and seeing["success"], seeing
    assert seeing["peak_chip_force"] < seeing["break_force"]
    assert max(seeing["counts"]) > 3000  # the arrays felt the pinch
    blind = _episode(blind=True, seed=102, steps=120)
    assert not blind["felt"] and blind["broken"] and not blind["success"]
    assert blind["peak_chip_force"] > blind["break_force"]


def test_the_ood_split_builds_the_wafer_and_bad_kwargs_are_named():
    from ttp_rl.envs.tasks.pick_place_chips import WAFER, PickPlaceChipsEnv
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env("PickPlaceChipsOOD-v1", history_length=0)
    try:
        env.set_seed(2)
        for _ in range(2):
            env.reset()
            lo, hi = WAFER["thickness"]
            assert lo <= env.base_env.ms_env.chip_thickness <= hi
    finally:
        env.close()
    with pytest.raises(ValueError, match="break_force must be a range"):
        PickPlaceChipsEnv(break_force=(5.0, 2.0))
    with pytest.raises(ValueError, match="second_object must be None or 'wafer'"):
        PickPlaceChipsEnv(second_object="noodle")
