"""A scripted VaseWiping-v1 expert: find the vase by touch, wipe its top at a press held by touch.

It reads only what a policy observes: the unified state (the tcp position in the robot root
frame), the hand's cell arrays (``("observation", "tactile_native", "inspire_right")``, raw
counts; the held sponge's press loads the palm array) and InitTracker's ``is_init``; the vase's
place and size are the task's nominal ones (:data:`ttp_rl.envs.tasks.vase_wiping.NOMINAL`),
never its simulated pose or the episode's draw. Per episode:

1. hover above the nominal vase's top, at the stroke's start (``-stroke`` along the axis), palm
   down (pitched by ``press_pitch`` so the palm array, which the sponge lies on, faces down);
2. descend by ``descend_speed`` per step until the arrays' sum exceeds ``contact_counts`` (the
   sponge touched the vase); if nothing is felt, the descent ends ``search_depth`` below the
   smallest vase's top (the task's radius range);
3. wipe along the axis to ``+stroke`` and back at ``wipe_speed`` per step, regulating the tcp's
   height target so that the arrays' sum stays at ``target_counts`` (a proportional-integral
   step, ``gain`` m per count plus the integral of ``integral_gain``, at most ``max_dz`` a step, never more than ``max_extra`` below where
   the descent ended);
4. lift.

With the touch zeroed (``expert_blind``) step 2 feels nothing: the expert descends to the bottom
of its search and wipes there, its regulation (reading zero) pushing on down to ``max_extra``
below it: too deep for every vase but one within ~2 mm of the smallest (measured on seed 0's 50
episodes per split: the vase knocked over in all of them). Stopped at the nominal vase's
contact height instead (``search_depth=-0.03, max_extra=0.003``), touch-blind, it wiped 4 of 50.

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

__all__ = ["VaseWipingExpert"]

_HOVER, _DESCEND, _WIPE, _LIFT, _DONE = range(5)
_ROOT_X = 0.615  # the robot base's distance behind the world origin (the task's layout)
#: the sponge's face centre relative to the tcp, palm down at the press pitch (world, m): the
#: sponge lies on the palm array, which is off the tcp's axis; its face 8 mm below the tcp
SPONGE_FROM_TCP = (0.0078, -0.009, -0.008)


class VaseWipingExpert(TensorDictModuleBase):
    """Scripted find-and-wipe policy for VaseWiping-v1 (see the module docstring).

    Keyword Args:
        press_pitch: the hand's pitch (rad, about the tcp's y axis) that puts the palm face down.
        hover: the sponge face's clearance over the largest vase's top while hovering (m).
        stroke: half-length of the wipe along the vase's axis (m).
        descend_speed: tcp descent per step while looking for contact (m).
        contact_counts: the arrays' sum (raw counts) that means contact.
        search_depth: how far below the smallest vase's top the search goes (m).
        target_counts: the arrays' sum held while wiping (the force band's middle).
        gain: height correction per count of error (m; the proportional term).
        integral_gain: growth per step and count of error of the correction's integral term
            (m; it follows a sloping surface without a steady error).
        max_dz: largest height correction per step (m).
        max_extra: deepest press below the contact height (m).
        wipe_speed: tcp travel per step along the axis while wiping (m).
        passes: strokes over the marks (there and back: 2).
        max_step: largest tcp translation per step while moving freely (m).
        seed: unused (the expert is deterministic), kept for the task's expert interface.
        embodiment: the embodiment whose unified state / action it uses.
        sensor: the cell-array sensor's uid.
    """

    def __init__(self, *, press_pitch: float = -0.19, hover: float = 0.02,
                 stroke: float = 0.095, descend_speed: float = 2.0e-3,
                 contact_counts: float = 300.0, search_depth: float = 0.005,
                 target_counts: float = 1700.0, gain: float = 1.0e-6,
                 integral_gain: float = 2.0e-7, max_dz: float = 1.5e-3,
                 max_extra: float = 0.025, wipe_speed: float = 5.0e-3, passes: int = 2,
                 max_step: float = 0.02, seed: int = 0, embodiment: str = "franka_inspire",
                 sensor: str = "inspire_right") -> None:
        super().__init__()
        from ttp_rl.envs.tasks.vase_wiping import NOMINAL, VaseWipingEnv
        from ttp_rl.spaces.action import slot
        from ttp_rl.spaces.embodiments import get_embodiment

        if int(passes) < 1 or not 0 < contact_counts < target_counts:
            raise ValueError(f"VaseWipingExpert: need passes >= 1 and 0 < contact_counts < "
                             f"target_counts; got {passes!r}, {contact_counts!r}, "
                             f"{target_counts!r}")
        self.embodiment = get_embodiment(embodiment)
        init = VaseWipingEnv.__init__.__kwdefaults__
        sx, sy, sz = SPONGE_FROM_TCP
        self.x = NOMINAL["x"] + _ROOT_X - sx  # the tcp over the nominal axis (root frame)
        self.y = NOMINAL["y"] - sy
        # the tcp's height when the sponge face touches the smallest / the largest vase's top
        self.lowest_z = 2.0 * init["radius"][0] - sz - float(search_depth)
        self.hover_z = 2.0 * init["radius"][1] - sz + float(hover)
        self.press_pitch, self.stroke = float(press_pitch), float(stroke)
        self.descend_speed, self.contact_counts = float(descend_speed), float(contact_counts)
        self.search_depth, self.target_counts = float(search_depth), float(target_counts)
        self.gain, self.max_dz, self.max_extra = float(gain), float(max_dz), float(max_extra)
        self.integral_gain = float(integral_gain)
        self.wipe_speed, self.passes, self.max_step = float(wipe_speed), int(passes), float(max_step)
        self.native_key = keys.tactile_native_key(sensor)
        self._pos, self._rot = slot("eef_position"), slot("eef_rotation")
        self._hand = slot("dexhand_position")
        self.state_ = None
        self.in_keys = [keys.STATE_KEY, self.native_key, "is_init"]
        self.out_keys = [keys.ACTION_KEY]

    def _reset(self, b: int) -> dict:
        return {"phase": [_HOVER] * b, "z": [None] * b, "found": [None] * b,
                "y": [None] * b, "pass": [0] * b, "integ": [0.0] * b}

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
            pos = self._step(i, state[i, self._pos].tolist(), float(counts[i]))
            action[i, self._pos] = torch.tensor(pos)
            action[i, self._rot] = torch.tensor([0.0, self.press_pitch, 0.0])
            action[i, self._hand] = 0.0  # the hand open (the sponge is held by its joint)
        td.set(keys.ACTION_KEY, action.reshape(*batch, -1))
        return td

    def _step(self, i: int, tcp: list[float], counts: float) -> list[float]:
        """One env's next tcp target (root frame), advancing its phase."""
        s = self.state_
        phase = s["phase"][i]
        start_y = self.y - self.stroke
        if phase == _HOVER:
            goal = [self.x, start_y, self.hover_z]
            if _near(tcp, goal, 4e-3):
                s["phase"][i], s["z"][i], s["y"][i] = _DESCEND, self.hover_z, start_y
            return self._toward(tcp, goal)
        if phase == _DESCEND:
            if counts > self.contact_counts or s["z"][i] <= self.lowest_z:
                s["found"][i] = s["z"][i]  # contact, or nothing felt down to the search's end
                s["phase"][i] = _WIPE
            else:
                s["z"][i] = max(self.lowest_z, s["z"][i] - self.descend_speed)
            return [self.x, start_y, s["z"][i]]
        if phase == _WIPE:
            err = counts - self.target_counts  # > 0: too hard, rise
            lim = self.max_dz
            s["integ"][i] = min(lim, max(-lim, s["integ"][i] + self.integral_gain * err))
            dz = min(lim, max(-lim, self.gain * err + s["integ"][i]))
            s["z"][i] = max(s["found"][i] - self.max_extra, s["z"][i] + dz)
            forward = s["pass"][i] % 2 == 0
            end_y = self.y + self.stroke if forward else start_y
            step = self.wipe_speed if forward else -self.wipe_speed
            y = s["y"][i] + step
            if (y - end_y) * step >= 0:  # the stroke's end
                y = end_y
                s["pass"][i] += 1
                if s["pass"][i] >= self.passes:
                    s["phase"][i] = _LIFT
            s["y"][i] = y
            return [self.x, y, s["z"][i]]
        goal = [self.x, s["y"][i], self.hover_z]
        if phase == _LIFT and _near(tcp, goal, 4e-3):
            s["phase"][i] = _DONE
        return self._toward(tcp, goal)

    def _toward(self, tcp: list[float], goal: list[float]) -> list[float]:
        """A target at most ``max_step`` from ``tcp`` toward ``goal``."""
        return step_toward(tcp, goal, self.max_step)
