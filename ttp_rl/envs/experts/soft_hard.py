"""A scripted SoftHard-v1 expert: press the object, feel how hard it pushes back, sort it.

It reads only what a policy observes: the unified state (the tcp position in the robot root
frame), the hand's cell arrays (``("observation", "tactile_native", "inspire_right")``, raw
counts) and InitTracker's ``is_init``; the object's place is the task's nominal start (it is
jittered by up to 1 cm, which the palm and the push tolerate), never its simulated pose or
stiffness. Per episode:

1. hover over the nominal object, the hand pitched by ``press_pitch`` so the palm array faces
   the object's top (the Inspire palm's heel sticks out below the array's face);
2. descend until the arrays feel contact (their sum above ``contact_counts``), then press
   ``press_depth`` below the tcp height where contact began and hold ``hold_steps`` steps;
3. decide: the arrays' sum (its peak over the hold) above ``hard_counts`` means hard (a hard
   object pushes back with the arm's force, a soft one with its spring's, ~1 N);
4. lift, move behind the object on the side away from the chosen box, lower the hand to push
   height and push the object into the box (the soft box lies in front: the straight
   fingertips push; the hard box to the right: the little-finger edge pushes); lift.

With the touch zeroed (``expert_blind``) step 2 never feels contact: it presses down to its
lowest press height, feels nothing there and sorts every object as soft.

It is a TensorDict module for ``ManiSkillTactileEnv`` wrapped by ``UnifiedActionTransform``
(``pd_ee_pose``, the eef rotation relative to the palm-down reference) and writes the unified
action ``[*B, 200]``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttp_rl import keys
from ttp_rl.envs.experts.motion import close as _near
from ttp_rl.envs.experts.motion import step_toward

__all__ = ["SoftHardExpert"]

_HOVER, _DESCEND, _HOLD, _LIFT, _SIDE, _LOWER, _PUSH, _DONE = range(8)
_ROOT_X = 0.615  # the robot base's distance behind the world origin (the task's layout)
PALM_ABOVE_TCP = 0.032  # the palm surface lies this far above the tcp when palm down (m)


class SoftHardExpert(TensorDictModuleBase):
    """Scripted press-and-sort policy for SoftHard-v1 (see the module docstring).

    Keyword Args:
        press_pitch: the hand's pitch while pressing (rad, about the tcp's y axis).
        press_offset: the tcp's x offset from the object while pressing (m; the palm array's
            centre lies distal of the tcp).
        descend_speed: tcp descent per step while looking for contact (m).
        contact_counts: the arrays' sum (raw counts) that means contact.
        press_depth: how far below the contact height the tcp presses (m).
        hold_steps: steps held at the press depth before deciding.
        hard_counts: the arrays' sum (its peak over the hold) above which the object is hard.
        push_height: the tcp's height over the table while pushing (m; the thumb, the hand's
            lowest part, hangs 8 mm above the tcp).
        reach: how far the hand's pushing edge leads the tcp toward the soft box (the
            fingertips) and toward the hard box (the little-finger edge) (m).
        gap: the leading edge's clearance from the object's nominal side before pushing (m).
        overshoot: how far past the box centre the object's nominal centre is pushed (m).
        max_step: largest tcp translation per step (m).
        push_speed: tcp translation per step while pushing (m).
        seed: unused (the expert is deterministic), kept for the task's expert interface.
        embodiment: the embodiment whose unified state / action it uses.
        sensor: the cell-array sensor's uid.
    """

    def __init__(self, *, press_pitch: float = 0.19, press_offset: float = -0.015,
                 descend_speed: float = 3.0e-3, contact_counts: float = 100.0,
                 press_depth: float = 4.0e-3, hold_steps: int = 3, hard_counts: float = 1200.0,
                 push_height: float = 0.0, reach: tuple[float, float] = (0.124, 0.042),
                 gap: float = 0.02, overshoot: float = 0.04,
                 max_step: float = 0.025, push_speed: float = 0.015, seed: int = 0, embodiment: str = "franka_inspire",
                 sensor: str = "inspire_right") -> None:
        super().__init__()
        from ttp_rl.envs.tasks.soft_hard import BIN_OFFSETS, NOMINAL_XY, SoftHardEnv
        from ttp_rl.spaces.action import slot
        from ttp_rl.spaces.embodiments import get_embodiment

        self.embodiment = get_embodiment(embodiment)
        self.obj = (NOMINAL_XY[0] + _ROOT_X, NOMINAL_XY[1])  # root frame
        init = SoftHardEnv.__init__.__kwdefaults__  # the task's object size ranges (m)
        self.min_height, self.max_height = init["height"]
        self.max_half = init["half_size"][1]
        self.bins = dict(BIN_OFFSETS)  # (dx, dy) from the nominal start
        self.press_pitch, self.press_offset = float(press_pitch), float(press_offset)
        self.descend_speed, self.contact_counts = float(descend_speed), float(contact_counts)
        self.press_depth, self.hold_steps = float(press_depth), int(hold_steps)
        self.hard_counts, self.push_height = float(hard_counts), float(push_height)
        self.reach, self.gap = (float(reach[0]), float(reach[1])), float(gap)
        self.overshoot, self.max_step = float(overshoot), float(max_step)
        self.push_speed = float(push_speed)
        self.native_key = keys.tactile_native_key(sensor)
        self._pos, self._rot = slot("eef_position"), slot("eef_rotation")
        self._hand = slot("dexhand_position")
        self.state_ = None
        self.in_keys = [keys.STATE_KEY, self.native_key, "is_init"]
        self.out_keys = [keys.ACTION_KEY]

    def _reset(self, b: int) -> dict:
        return {"phase": [_HOVER] * b, "target": [None] * b, "contact_z": [None] * b,
                "hold": [0] * b, "decided": [None] * b, "felt": [0.0] * b}

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        state = td.get(keys.STATE_KEY)  # [*B, 200]
        batch = state.shape[:-1]
        state = state.reshape(-1, state.shape[-1])  # [b, 200]
        b = state.shape[0]
        counts = td.get(self.native_key).reshape(b, -1).sum(-1)  # [b] raw counts
        init = td.get("is_init", torch.zeros(b, 1, dtype=torch.bool)).reshape(b)
        if self.state_ is None or len(self.state_["phase"]) != b:
            self.state_ = self._reset(b)
        action = torch.zeros(b, state.shape[-1])
        for i in range(b):
            if bool(init[i]):
                for k, v in self._reset(1).items():
                    self.state_[k][i] = v[0]
            pos, pitch = self._step(i, state[i, self._pos].tolist(), float(counts[i]))
            action[i, self._pos] = torch.tensor(pos)
            action[i, self._rot] = torch.tensor([0.0, pitch, 0.0])
            action[i, self._hand] = 0.0  # the hand open
        td.set(keys.ACTION_KEY, action.reshape(*batch, -1))
        return td

    def _step(self, i: int, tcp: list[float], counts: float) -> tuple[list[float], float]:
        """One env's next tcp target (root frame) and pitch, advancing its phase."""
        s = self.state_
        ox, oy = self.obj
        hover_z = self.max_height + 0.01 - PALM_ABOVE_TCP
        push_z = self.push_height
        phase = s["phase"][i]
        px = ox + self.press_offset
        if phase == _HOVER:
            goal = [px, oy, hover_z]
            if _near(tcp, goal, 4e-3):
                s["phase"][i], s["target"][i] = _DESCEND, hover_z
            return self._toward(tcp, goal), self.press_pitch
        if phase == _DESCEND:
            lowest = self.min_height - PALM_ABOVE_TCP - self.press_depth
            if counts > self.contact_counts:
                s["contact_z"][i] = tcp[2]
                s["phase"][i] = _HOLD
            elif s["target"][i] <= lowest:  # nothing felt down to the lowest press
                s["contact_z"][i] = lowest + self.press_depth
                s["phase"][i] = _HOLD
            else:
                s["target"][i] = max(lowest, s["target"][i] - self.descend_speed)
            return [px, oy, s["target"][i]], self.press_pitch
        if phase == _HOLD:
            z = s["contact_z"][i] - self.press_depth
            s["hold"][i] += 1
            s["felt"][i] = max(s["felt"][i], counts)  # contact points move: the hold's peak
            if s["hold"][i] > self.hold_steps:
                soft = s["felt"][i] <= self.hard_counts
                s["decided"][i] = "soft" if soft else "hard"
                s["phase"][i] = _LIFT
            return [px, oy, z], self.press_pitch
        soft = s["decided"][i] == "soft"
        bx, by = self.bins[s["decided"][i]]
        dist = (bx * bx + by * by) ** 0.5
        dx, dy = bx / dist, by / dist  # the push direction
        lead = self.reach[0] if soft else self.reach[1]  # the pushing edge's lead (m)
        back = lead + self.max_half + self.gap
        start = [ox - dx * back, oy - dy * back]
        ahead = dist + self.overshoot - lead - self.max_half
        end = [ox + dx * ahead, oy + dy * ahead]
        if phase == _LIFT:
            goal = [*tcp[:2], hover_z]
            if tcp[2] > hover_z - 4e-3:
                s["phase"][i] = _SIDE
            return self._toward(tcp, goal), 0.0
        if phase == _SIDE:
            goal = [*start, hover_z]
            if _near(tcp, goal, 4e-3):
                s["phase"][i] = _LOWER
            return self._toward(tcp, goal), 0.0
        if phase == _LOWER:
            goal = [*start, push_z]
            if _near(tcp, goal, 6e-3):
                s["phase"][i] = _PUSH
            return self._toward(tcp, goal), 0.0
        if phase == _PUSH:
            goal = [*end, push_z]
            if _near(tcp, goal, 4e-3):
                s["phase"][i] = _DONE
            return self._toward(tcp, goal, self.push_speed), 0.0
        return self._toward(tcp, [*end, hover_z]), 0.0

    def _toward(self, tcp: list[float], goal: list[float], step: float | None = None) -> list[float]:
        """A target at most ``step`` (default ``max_step``) from ``tcp`` toward ``goal``."""
        return step_toward(tcp, goal, self.max_step if step is None else step)
