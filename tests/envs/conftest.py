"""Fixtures shared by the env tests."""

import pytest


@pytest.fixture(scope="module")
def gym_env(request):
    """The test module's task ``ID`` as a bare ManiSkill env (state observations, the
    ``pd_ee_pose`` controller, 500-step episodes), built once per module."""
    import gymnasium as gym

    from ttp_rl.envs.tasks import task_module

    env_id = request.module.ID
    task_module(env_id)
    env = gym.make(env_id, obs_mode="state", control_mode="pd_ee_pose", max_episode_steps=500)
    yield env
    env.close()
