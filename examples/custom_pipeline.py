"""Compose TTP in your own pipeline: policy + tactile ManiSkill env + TorchRL ``Collector``.

    python examples/custom_pipeline.py                 # tiny model, 2 x 24 frames

What each line builds:

1. a TTP policy (:func:`ttp_rl.modules.make_ttp_policy`), a composition of keyed components
   (logged: ``policy.describe()``; the README shows how to replace one); ``key_map`` writes its
   sampled chunk ``[*B, K, 200]`` straight at ``("vla_action", "chunk")``, the key TorchRL's
   :class:`~torchrl.modules.MultiStepActorWrapper` executes;
2. the env: :class:`ttp_rl.envs.ManiSkillTactileEnv` with the project's transforms
   (:func:`ttp_rl.envs.make_tactile_env`: ``InitTracker``, the unified 200-dim action map with the
   gripper-down eef reference, the strided tactile history), rendering the base camera at the
   model's image size;
3. :func:`ttp_rl.envs.chunked_policy`: executes each chunk one step at a time, re-planning every
   ``replan_interval`` steps;
4. a TorchRL :class:`~torchrl.collectors.Collector` over them.

The policy here is untrained and acts in the raw unified space. A trained one also needs its
normalisers around it (normalise the state, denormalise the chunk): see
:func:`ttp_rl.envs.actor.make_env_actor`, which also keeps the privileged
``("info", ...)`` entries away from the policy.
"""

from __future__ import annotations

import logging

import torch

log = logging.getLogger("custom_pipeline")


def build(*, env_id: str = "TactilePlugIn-v1", config=None, replan_interval: int = 4,
          max_episode_steps: int | None = None, seed: int = 0):
    """The policy, the env and the chunked actor; ``config`` defaults to the tiny TTP with the
    paper's real-robot post-training horizon (chunk 24, history 4, stride 4)."""
    from ttp_rl import keys
    from ttp_rl.envs import chunked_policy, make_tactile_env
    from ttp_rl.modules import get_config, make_ttp_policy

    config = get_config("tiny", chunk=24, history=4) if config is None else config
    policy = make_ttp_policy(config, key_map={keys.ACTION_SAMPLE_KEY: keys.ACTION_CHUNK_KEY})
    env = make_tactile_env(
        env_id,
        obs_mode="rgb",  # the understanding expert reads the base camera
        history_length=config.history,
        history_stride=4,
        max_episode_steps=max_episode_steps,
        seed=seed,
        env_kwargs={"sensor_configs": {"width": config.image_size, "height": config.image_size}},
    )
    log.info("the policy's components:\n%s", policy.describe())
    actor = chunked_policy(policy, n_steps=config.chunk, replan_interval=replan_interval)
    return policy, env, actor


def main(*, frames_per_batch: int = 24, total_frames: int = 48, **build_kwargs) -> list:
    """Collect ``total_frames`` frames with the TTP policy; returns the collected batches."""
    from torchrl.collectors import Collector

    from ttp_rl import keys

    torch.manual_seed(0)
    policy, env, actor = build(**build_kwargs)
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=total_frames)
    batches = []
    try:
        with torch.no_grad():
            for batch in collector:
                batches.append(batch)
                success = batch.get(("next", *keys.SUCCESS_KEY)).float().mean()
                log.info("batch %d: %s frames, image %s, success rate %.2f", len(batches),
                         batch.numel(), tuple(batch.get(keys.IMAGE_KEY).shape), float(success))
    finally:
        collector.shutdown()
        if not env.is_closed:
            env.close()
    return batches


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    main()
