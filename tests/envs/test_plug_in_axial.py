"""The former PlugIn design, TactilePlugInAxial-v1, and its scripted touch expert (simulator)."""

import pytest

from ttp_rl import keys

pytestmark = pytest.mark.sim


@pytest.mark.parametrize("estimate_noise", [None, 1.0e-3])
def test_expert_succeeds_on_a_fixed_seed(estimate_noise):
    """The default expert, and one whose socket estimate is off by more than the clearance, so
    that the pins jam and it has to search by touch."""
    from ttp_rl.envs.experts.plug_in_axial import PlugInAxialExpert
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env("TactilePlugInAxial-v1", history_length=0)
    try:
        env.set_seed(4)
        kwargs = {} if estimate_noise is None else {"estimate_noise": estimate_noise}
        expert = PlugInAxialExpert(seed=0, **kwargs)
        td = env.rollout(150, policy=expert, break_when_any_done=True)
        info = td["next", keys.ENV_INFO_KEY]
        assert bool(info["success"][-1])
        assert not info["fail"].any() and not info["action_clipped"].any()
        assert float(info["plug_socket_force"][0]) == 0.0  # the first step: no contact yet
        if estimate_noise is not None:  # it needed touch: the pins jammed before going in
            assert int(expert._state["tries"][0]) >= 1
            assert float(info["pad_force"][..., 1:].norm(dim=-1).sum(-1).max()) > expert.jam_shear
            assert float(info["plug_socket_force"].max()) > 1.0  # the jam pushes on the socket
    finally:
        env.close()
