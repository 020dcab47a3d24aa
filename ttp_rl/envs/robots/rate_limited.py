"""A joint-position PD controller whose target moves at most ``max_delta`` per control step.

The Inspire hand's mimic joints are driven by PhysX fixed tendons, and a large jump of the driven
joints' targets between two control steps can make the tendon solve diverge (the hand's links
turn NaN and the episode ends ``physics_unstable``). Measured with
``scripts/probe_hand_blowup.py`` (the SoftHard expert with N(0, 0.3) rad noise on its hand
targets, 12 episodes of 120 steps, AMD EPYC): 11/12 episodes blew up without a limit, 2/12 with
0.1 rad per step, 0/12 with 0.05 rad (the noisy expert then solved 12/12); Peeling 7/12 -> 1/12
at 0.1. A real hand is limited the same way: its fingers move at a finite speed.

So :class:`RateLimitedJointPosController` takes *absolute* targets (as ManiSkill's
``PDJointPosController`` with ``use_delta=False``) and moves its held target
``_target_qpos`` toward each new command by at most ``max_delta`` per joint per control step:
``target <- target + clamp(action - target, -max_delta, max_delta)``. A command is not clipped
away: held, it is reached over several steps (a full Inspire finger close, 1.34 rad, takes 27
steps = 1.35 s at 20 Hz with the default 0.05 rad). ``_target_qpos`` restarts at the joints'
qpos on reset (ManiSkill's ``reset``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ttp_rl.envs.vulkan import import_sapien

import_sapien()  # before mani_skill (Vulkan set-up)

from mani_skill.agents.controllers import (  # noqa: E402
    PDJointPosController,
    PDJointPosControllerConfig,
)

__all__ = ["RateLimitedJointPosController", "RateLimitedJointPosControllerConfig"]


class RateLimitedJointPosController(PDJointPosController):
    """Absolute joint targets, each step's change limited to ``config.max_delta`` (rad)."""

    config: RateLimitedJointPosControllerConfig

    def set_action(self, action):
        action = self._preprocess_action(action)  # [B, J] absolute targets (rad)
        step = torch.as_tensor(self.config.max_delta, dtype=action.dtype, device=action.device)
        target = self._target_qpos + torch.clamp(action - self._target_qpos, -step, step)
        self._step = 0
        self._start_qpos = self.qpos
        self._target_qpos = target.clone()  # [B, J]
        if self.config.interpolate:
            self._step_size = (self._target_qpos - self._start_qpos) / self._sim_steps
        else:
            self.set_drive_targets(self._target_qpos)


@dataclass
class RateLimitedJointPosControllerConfig(PDJointPosControllerConfig):
    """``PDJointPosControllerConfig`` (absolute targets) with ``max_delta``: the most a joint's
    target moves in one control step (rad; > 0)."""

    max_delta: float = 0.05
    controller_cls = RateLimitedJointPosController

    def __post_init__(self):
        if not self.max_delta > 0:
            raise ValueError(f"max_delta={self.max_delta}: expected a positive step (rad)")
        if self.use_delta:
            raise ValueError("RateLimitedJointPosControllerConfig takes absolute targets: "
                             "use_delta must be False")
