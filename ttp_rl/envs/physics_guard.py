"""Runaway detection for :class:`~ttp_rl.envs.env.ManiSkillTactileEnv`: a simulator state that
is finite but has blown up.

A PhysX blow-up does not always reach NaN / inf: driven at its limits, the Inspire hand's
tendon-coupled joints can diverge to joint speeds of ~1e12 rad/s and positions of ~1e9 rad, all
finite. :class:`PhysicsGuard` looks at every articulation and every dynamic rigid body of the
scene after each step and names the first that is beyond what the tasks ever reach:

- a joint position outside its limits by more than ``joint_limit_slack`` (rad or m; PhysX keeps
  them within ~0.01 even under the controller's largest targets), or non-finite;
- a joint speed, an articulation root's or a body's linear (m/s) or angular (rad/s) speed above
  ``max_speed`` (the tasks' largest, under random and bang-bang actions at the controller's
  limits: ~45 rad/s for a dropped plug's spin, ~42 rad/s for a finger joint), or non-finite.

The env treats a fault like a non-finite state: the step is flagged ``info.physics_unstable``,
its observation and info repeat the last sane step's, the episode is truncated and the next reset
rebuilds the scene. One check costs ~20 us (CPU physics, one env, a 2-core AMD EPYC; a step
~10 ms).
"""

from __future__ import annotations

import operator

import numpy as np

__all__ = ["PhysicsGuard"]


class PhysicsGuard:
    """Flags a runaway simulator state (see the module docstring).

    Args:
        max_speed: the largest joint speed (rad/s or m/s) and body speed (m/s, rad/s) taken as
            physical.
        joint_limit_slack: how far (rad or m) a joint may be outside its limits.
    """

    def __init__(self, max_speed: float = 1e3, joint_limit_slack: float = 0.5) -> None:
        if not max_speed > 0 or not joint_limit_slack >= 0:
            raise ValueError(f"max_speed must be > 0 and joint_limit_slack >= 0, got "
                             f"{max_speed!r}, {joint_limit_slack!r}")
        self.max_speed, self.joint_limit_slack = float(max_speed), float(joint_limit_slack)
        self._arts: list = []
        self._bodies: list = []

    def bind(self, ms_env) -> None:
        """Cache the scene's articulations (with their widened limits) and its dynamic bodies
        (after each reset: a reconfiguration rebuilds them)."""
        system = ms_env.scene.sub_scenes[0].physx_system  # CPU physics: one sub-scene
        arts = dict.fromkeys(link.articulation for link in
                             system.get_articulation_link_components())
        slack = self.joint_limit_slack
        self._arts = []
        for art in arts:
            limits = np.asarray(art.qlimits, np.float64).reshape(-1, 2)  # [dof, 2]
            self._arts.append((art, (limits[:, 0] - slack).tolist(),
                               (limits[:, 1] + slack).tolist()))
        self._bodies = [b for b in system.get_rigid_dynamic_components() if not b.kinematic]

    def _fast(self, values) -> float | None:
        """The first of ``values`` (Python floats) whose magnitude exceeds ``max_speed`` or is
        NaN, else None (the checks in Python floats: cheaper than numpy's on a few values)."""
        if all(map(self.max_speed.__ge__, map(abs, values))):
            return None
        return next(v for v in values if not abs(v) <= self.max_speed)

    def fault(self) -> str | None:
        """``None`` if the scene is sane, else what is not (one sentence naming the object)."""
        le, fast = operator.le, self._fast
        for art, low, high in self._arts:
            q = art.qpos.tolist()  # [dof]
            if not (all(map(le, low, q)) and all(map(le, q, high))):  # False on NaN
                i = next(i for i, v in enumerate(q) if not low[i] <= v <= high[i])
                return f"{art.name}: joint {i} at {q[i]:.3g}, limits {art.qlimits[i].tolist()}"
            for what, v in (("joint speed", art.qvel), ("root linear speed",
                            art.root_linear_velocity), ("root angular speed",
                            art.root_angular_velocity)):
                bad = fast(v.tolist())
                if bad is not None:
                    return f"{art.name}: {what} {abs(bad):.3g} beyond {self.max_speed:.3g}"
        for body in self._bodies:
            for what, v in (("linear speed", body.linear_velocity),
                            ("angular speed", body.angular_velocity)):
                bad = fast(v.tolist())
                if bad is not None:
                    name = body.entity.name
                    return f"{name}: {what} {abs(bad):.3g} beyond {self.max_speed:.3g}"
        return None
