"""A scripted PickPlaceChips-v1 expert: find the chip by touch, pinch it no harder than it
takes to lift it, carry it to the plate, let go.

It reads only what a policy observes: the unified state (the tcp position in the robot root
frame and the hand's joint positions), the hand's cell arrays (``("observation",
"tactile_native", "inspire_right")``, raw counts) and InitTracker's ``is_init``; the chip's
place is the rack's nominal one (it is jittered by millimetres) and its height the task's
nominal range, never its simulated pose, size or break force. Per episode:

1. shape the hand for a pinch (the thumb rotated across the palm, the index and middle fingers
   half open, the others straight) and lower it ``back_off`` behind the rack, the pinch point
   ``pinch_below_top`` below the tallest chip's top edge;
2. slide forward ``slide_speed`` per step until the thumb arrays feel the chip's near face
   (``contact_counts``), and stop where the hand is;
3. close the index and middle fingers ``close_speed`` rad per step (a third of it once they
   touch) until the finger and thumb arrays together read ``pinch_counts``, then ramp them
   ``squeeze`` rad past the angle where that happened: through the compliant finger drives a
   pinch of a few newtons, enough to lift the chip out of its slot and below its least break
   force;
4. lift slowly out of the rack, carry the chip over the plate (squeezing up to ``max_regrip``
   rad more if the arrays' reading falls below ``regrip`` of the pinch's: it slips), lower it
   to ``release_height`` and open the fingers ``release_speed`` per step; lift the hand away.

With the touch zeroed (``expert_blind``) step 2 slides to its limit and step 3 closes the
fingers to ``max_close``, their lower bound: the pinch crushes the chip (or, where the slide
pushed it over, grips nothing).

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

__all__ = ["PickPlaceChipsExpert", "PINCH_IN_TCP"]

_APPROACH, _DESCEND, _SLIDE, _CLOSE, _SQUEEZE, _LIFT, _CARRY, _LOWER, _RELEASE, _AWAY = range(10)
_ROOT_X = 0.615  # the robot base's distance behind the world origin (the task's layout)
#: the pinch point (x, y, z), m, as an offset of the tcp in the root frame when the hand is palm
#: down (the tcp's x along the root x, its z down): the thumb and index tips meet at
#: (0.063, 0.025, -0.012) (measured at thumb CMC yaw -1.30, pitch -0.25, index MCP -0.55); x is
#: 7 mm further so the thumb comes down behind the chip; with two fingers y is 0.019, between
#: the index and middle tips
PINCH_IN_TCP = (0.070, 0.025, -0.012)
#: the cell ranges of the index (tip, nail, pad) and the thumb (tip, nail, middle, pad) arrays
#: in the flat reading of ``inspire_cell_arrays("right")`` (the middle finger's: 370-555)
_INDEX_CELLS, _THUMB_CELLS = slice(555, 740), slice(740, 950)
#: the hand's native joint order (INSPIRE_DOF_NAMES): little, ring, middle, index, thumb bend
#: (CMC pitch), thumb rotate (CMC yaw)
_INDEX = 3


class PickPlaceChipsExpert(TensorDictModuleBase):
    """Scripted pinch-and-place policy for PickPlaceChips-v1 (see the module docstring).

    Keyword Args:
        thumb: (CMC yaw, CMC pitch) of the pinch (rad).
        open_index: the pinching fingers' MCP angle before closing and after letting go (rad).
        start_close: the angle the close starts from (rad; the chip is not reached before it
            for any rack position).
        close_speed: the fingers' closing per step (rad).
        contact_counts: the raw counts (of the thumb arrays while sliding, of the fingers' and
            the thumb's together while closing) that mean a touch; the close slows to a third.
        pinch_counts: the fingers' and the thumb's counts together that mean a pinch.
        squeeze: how far past the pinch angle the fingers are held (rad).
        max_close: the fingers' lowest target (rad): where the close stops if nothing is felt.
        pinch_below_top: the pinch point's depth below the tallest chip's top (m).
        carry_height: the tcp's height over the table while carrying (m).
        release_height: the pinch point's height over the plate when letting go (m).
        release_speed: the fingers' opening per step when letting go (rad).
        max_step: largest tcp translation per step (m).
        back_off: how far behind the rack's nominal place the thumb comes down, and how far
            past it the slide goes at most (m).
        slide_speed: the slide's tcp advance per step (m).
        lift_step: the tcp's rise per step for the first 1.5 cm of the lift (m).
        regrip, max_regrip: while carrying, the share of the pinch's reading below which the
            fingers squeeze further, and by how much at most (rad).
        two_fingers: pinch with the index and middle fingers (else the index alone).
        seed: unused (the expert is deterministic), kept for the task's expert interface.
        embodiment: the embodiment whose unified state / action it uses.
        sensor: the cell-array sensor's uid.
    """

    def __init__(self, *, thumb: tuple[float, float] = (-1.30, -0.25), open_index: float = -0.2,
                 start_close: float = -0.34, close_speed: float = 0.012,
                 contact_counts: float = 200.0, pinch_counts: float = 3000.0,
                 squeeze: float = 0.08, max_close: float = -0.8,
                 pinch_below_top: float = 0.024, carry_height: float = 0.12,
                 release_height: float = 0.030, release_speed: float = 0.02,
                 max_step: float = 0.02,
                 back_off: float = 0.012, slide_speed: float = 0.0015,
                 lift_step: float = 0.004, regrip: float = 0.15, max_regrip: float = 0.03,
                 two_fingers: bool = True, seed: int = 0,
                 embodiment: str = "franka_inspire", sensor: str = "inspire_right") -> None:
        super().__init__()
        from ttp_rl.envs.tasks.pick_place_chips import PLATE_XY, RACK_XY, PickPlaceChipsEnv
        from ttp_rl.spaces.action import slot
        from ttp_rl.spaces.embodiments import get_embodiment

        self.embodiment = get_embodiment(embodiment)
        init = PickPlaceChipsEnv.__init__.__kwdefaults__  # the task's nominal chip sizes (m)
        self.top = init["height"][1]
        self.rack = (RACK_XY[0] + _ROOT_X, RACK_XY[1])  # root frame
        self.plate = (PLATE_XY[0] + _ROOT_X, PLATE_XY[1])
        self.thumb = (float(thumb[0]), float(thumb[1]))
        self.open_index, self.start_close = float(open_index), float(start_close)
        self.close_speed, self.contact_counts = float(close_speed), float(contact_counts)
        self.squeeze, self.max_close = float(squeeze), float(max_close)
        self.pinch_counts = float(pinch_counts)
        self.pinch_below_top, self.carry_height = float(pinch_below_top), float(carry_height)
        self.release_height, self.max_step = float(release_height), float(max_step)
        self.release_speed = float(release_speed)
        self.back_off, self.slide_speed = float(back_off), float(slide_speed)
        self.lift_step, self.regrip = float(lift_step), float(regrip)
        self.max_regrip, self.two_fingers = float(max_regrip), bool(two_fingers)
        self.pinch_in_tcp = (PINCH_IN_TCP[0], 0.019 if two_fingers else PINCH_IN_TCP[1],
                             PINCH_IN_TCP[2])
        self._finger_cells = slice(370, 740) if two_fingers else _INDEX_CELLS
        self.native_key = keys.tactile_native_key(sensor)
        self._pos, self._rot = slot("eef_position"), slot("eef_rotation")
        self._hand = self.embodiment.field_slice("right_inspire")  # native [6]
        self._unified_hand = self._hand_indices()
        self.state_ = None
        self.in_keys = [keys.STATE_KEY, self.native_key, "is_init"]
        self.out_keys = [keys.ACTION_KEY]

    def _hand_indices(self) -> list[int]:
        """The unified dims of the native hand joints, in native order."""
        native = torch.zeros(1, self.embodiment.native_dim)
        out = []
        for k in range(self._hand.stop - self._hand.start):
            native.zero_()
            native[0, self._hand.start + k] = 1.0
            unified = self.embodiment.to_unified(native, validate=False)[0]  # [200]
            out.append(int(unified.abs().argmax()))
        return out

    def _reset(self, b: int) -> dict:
        return {"phase": [_APPROACH] * b, "index": [self.open_index] * b, "felt": [False] * b,
                "x": [None] * b, "z": [None] * b, "hold": [None] * b, "grip": [0.0] * b}

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        state = td.get(keys.STATE_KEY)  # [*B, 200]
        batch = state.shape[:-1]
        state = state.reshape(-1, state.shape[-1])  # [b, 200]
        b = state.shape[0]
        native = self.embodiment.from_unified(state, strict=False, validate=False)  # [b, D]
        cells = td.get(self.native_key).reshape(b, -1)  # [b, 1062] raw counts
        # both sides of the pinch (the index often touches the chip beside its arrays; the
        # thumb, which the slide already put against the chip, then feels the pinch alone)
        counts = cells[:, self._finger_cells].sum(-1) + cells[:, _THUMB_CELLS].sum(-1)  # [b]
        init = td.get("is_init", torch.zeros(b, 1, dtype=torch.bool)).reshape(b)
        thumb = cells[:, _THUMB_CELLS].sum(-1)  # [b]
        if self.state_ is None or len(self.state_["phase"]) != b:
            self.state_ = self._reset(b)
        action = torch.zeros(b, state.shape[-1])
        for i in range(b):
            if bool(init[i]):
                for k, v in self._reset(1).items():
                    self.state_[k][i] = v[0]
            hand_q = native[i, self._hand].tolist()
            pos, index = self._step(i, state[i, self._pos].tolist(), hand_q[_INDEX],
                                    float(counts[i]), float(thumb[i]))
            action[i, self._pos] = torch.tensor(pos)
            action[i, self._rot] = 0.0  # palm down
            # native order: little, ring, middle, index, thumb bend (pitch), thumb rotate (yaw)
            middle = index if self.two_fingers else 0.0
            hand = [0.0, 0.0, middle, index, self.thumb[1], self.thumb[0]]
            action[i, self._unified_hand] = torch.tensor(hand)
        td.set(keys.ACTION_KEY, action.reshape(*batch, -1))
        return td

    def _pinch_goal(self, xy, z: float) -> list[float]:
        """The tcp target that puts the pinch point at ``(*xy, z)`` (root frame)."""
        dx, dy, dz = self.pinch_in_tcp
        return [xy[0] - dx, xy[1] - dy, z - dz]

    def _step(self, i: int, tcp: list[float], index_q: float, counts: float, thumb: float):
        """One env's next tcp target (root frame) and index target, advancing its phase."""
        s = self.state_
        phase = s["phase"][i]
        pinch_z = self.top - self.pinch_below_top
        back = (self.rack[0] - self.back_off, self.rack[1])  # the thumb clear of any chip
        over = self._pinch_goal(back, self.carry_height)
        if phase == _APPROACH:
            if _near(tcp, over, 5e-3):
                s["phase"][i] = _DESCEND
            return self._toward(tcp, over), self.open_index
        if phase == _DESCEND:
            goal = self._pinch_goal(back, pinch_z)
            if _near(tcp, goal, 2e-3):
                s["phase"][i], s["x"][i] = _SLIDE, goal[0]
            return self._toward(tcp, goal), self.open_index
        if phase == _SLIDE:  # forward until the thumb feels the chip's near face
            limit = self._pinch_goal((self.rack[0] + self.back_off, 0.0), 0.0)[0]
            if thumb >= self.contact_counts:  # stop where the hand is (its target leads it)
                s["x"][i] = tcp[0] - self.slide_speed
                s["phase"][i], s["index"][i] = _CLOSE, self.start_close
            elif s["x"][i] >= limit:
                s["phase"][i], s["index"][i] = _CLOSE, self.start_close
            else:
                s["x"][i] = min(limit, s["x"][i] + self.slide_speed)
            return [s["x"][i], tcp[1], tcp[2]], self.open_index
        if phase == _CLOSE:
            goal = [s["x"][i], tcp[1], tcp[2]]
            if counts >= self.pinch_counts:  # pinched: squeeze on from where the finger is
                s["hold"][i] = max(self.max_close, index_q - self.squeeze)
                s["felt"][i], s["phase"][i] = True, _SQUEEZE
            elif s["index"][i] <= self.max_close:  # nothing felt down to the lowest target
                s["phase"][i], s["z"][i] = _LIFT, tcp[2]
            else:  # slower once the chip is touched
                speed = self.close_speed / (3.0 if counts >= self.contact_counts else 1.0)
                s["index"][i] = max(self.max_close, s["index"][i] - speed)
            return goal, s["index"][i]
        if phase == _SQUEEZE:  # ramp the index to its hold angle
            s["index"][i] = max(s["hold"][i], s["index"][i] - self.close_speed / 3.0)
            if s["index"][i] <= s["hold"][i]:
                s["phase"][i], s["z"][i], s["grip"][i] = _LIFT, tcp[2], counts
            return [s["x"][i], tcp[1], tcp[2]], s["index"][i]
        if phase in (_LIFT, _CARRY, _LOWER) and s["felt"][i] and (
                counts < self.regrip * s["grip"][i]):  # slipping: squeeze a little more
            floor = max(self.max_close, s["hold"][i] - self.max_regrip)
            s["index"][i] = max(floor, s["index"][i] - self.close_speed / 3.0)
        index = s["index"][i]
        high = self._pinch_goal(self.plate, self.carry_height)
        if phase == _LIFT:  # slowly until the chip is out of its rack
            goal = [*tcp[:2], high[2]]
            if tcp[2] > high[2] - 5e-3:
                s["phase"][i] = _CARRY
            slow = tcp[2] < s["z"][i] + 0.015
            return self._toward(tcp, goal, self.lift_step if slow else None), index
        if phase == _CARRY:
            if _near(tcp, high, 5e-3):
                s["phase"][i] = _LOWER
            return self._toward(tcp, high), index
        low = self._pinch_goal(self.plate, self.release_height)
        if phase == _LOWER:
            if _near(tcp, low, 3e-3):
                s["phase"][i] = _RELEASE
            return self._toward(tcp, low), index
        if phase == _RELEASE:
            s["index"][i] = min(self.open_index, index + self.release_speed)
            if s["index"][i] >= self.open_index:
                s["phase"][i] = _AWAY
            return low, s["index"][i]
        return self._toward(tcp, high), self.open_index

    def _toward(self, tcp: list[float], goal: list[float], step: float | None = None):
        """A target at most ``step`` (default ``max_step``) from ``tcp`` toward ``goal``."""
        return step_toward(tcp, goal, self.max_step if step is None else step)
