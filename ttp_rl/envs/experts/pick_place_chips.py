"""A scripted PickPlaceChips-v1 expert: pinch the chip until the fingertips feel it, no harder,
carry it to the plate, let go.

It reads only what a policy observes: the unified state (the tcp position in the robot root
frame and the hand's joint positions), the hand's cell arrays (``("observation",
"tactile_native", "inspire_right")``, raw counts) and InitTracker's ``is_init``; the chip's
place is the rack's nominal one (it is jittered by millimetres) and its size the task's
nominal range, never its simulated pose, size or break force. Per episode:

1. shape the hand for a pinch (thumb rotated across the palm, index half open, the other
   fingers straight), move over the rack and lower the hand until the pinch point lies
   ``pinch_below_top`` below the tallest chip's top edge;
2. close the index finger ``close_speed`` rad per step toward the thumb until the index and
   thumb arrays together read ``contact_counts`` (the chip is between them), then hold the
   index ``squeeze`` rad past the angle where that happened: a pinch of about 1 N through the
   compliant finger drive, below the chip's least break force;
3. lift, carry the chip over the plate, lower it to ``release_height`` and open the index;
   lift the hand away.

With the touch zeroed (``expert_blind``) step 2 never feels the chip: the index closes to
``max_close``, its lower bound, and the pinch crushes it.

It is a TensorDict module for ``ManiSkillTactileEnv`` wrapped by ``UnifiedActionTransform``
(``pd_ee_pose``, the eef rotation relative to the palm-down reference) and writes the unified
action ``[*B, 200]``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttp_rl import keys

__all__ = ["PickPlaceChipsExpert", "PINCH_IN_TCP"]

_APPROACH, _DESCEND, _SLIDE, _CLOSE, _LIFT, _CARRY, _LOWER, _RELEASE, _AWAY = range(9)
_ROOT_X = 0.615  # the robot base's distance behind the world origin (the task's layout)
#: where the thumb and index tips meet (x, y, z), m, as an offset of the tcp in the root frame
#: when the hand is palm down (the tcp's x along the root x, its z down): measured at thumb
#: CMC yaw -1.30, pitch -0.25, index MCP -0.55
PINCH_IN_TCP = (0.070, 0.025, -0.012)
#: the cell ranges of the index (tip, nail, pad) and the thumb (tip, nail, middle, pad) arrays
#: in the flat reading of ``inspire_cell_arrays("right")``
_INDEX_CELLS, _THUMB_CELLS = slice(555, 740), slice(740, 950)
#: the hand's native joint order (INSPIRE_DOF_NAMES): little, ring, middle, index, thumb bend
#: (CMC pitch), thumb rotate (CMC yaw)
_INDEX = 3


class PickPlaceChipsExpert(TensorDictModuleBase):
    """Scripted pinch-and-place policy for PickPlaceChips-v1 (see the module docstring).

    Keyword Args:
        thumb: (CMC yaw, CMC pitch) of the pinch (rad).
        open_index: the index MCP angle before closing (rad).
        start_close: the index angle the close starts from (rad; the chip is not reached
            before it for any rack position).
        close_speed: index closing per step (rad).
        contact_counts: the raw counts (of the thumb arrays while sliding, of the weaker of the
            thumb and index sides while closing) that mean a touch; the close slows to a third.
        pinch_counts: the weaker side's counts that mean the chip is pinched.
        squeeze: how far past the contact angle the index is held (rad).
        max_close: the index's lowest target (rad): where the close stops if nothing is felt.
        pinch_below_top: the pinch point's depth below the tallest chip's top (m).
        carry_height: the tcp's height over the table while carrying (m).
        release_height: the pinch point's height over the plate when letting go (m).
        max_step: largest tcp translation per step (m).
        seed: unused (the expert is deterministic), kept for the task's expert interface.
        embodiment: the embodiment whose unified state / action it uses.
        sensor: the cell-array sensor's uid.
    """

    def __init__(self, *, thumb: tuple[float, float] = (-1.30, -0.25), open_index: float = -0.2,
                 start_close: float = -0.34, close_speed: float = 0.012,
                 contact_counts: float = 200.0, pinch_counts: float = 2000.0,
                 squeeze: float = 0.015, max_close: float = -0.8,
                 pinch_below_top: float = 0.018, carry_height: float = 0.12,
                 release_height: float = 0.035, max_step: float = 0.02,
                 back_off: float = 0.012, slide_speed: float = 0.0015,
                 lift_step: float = 0.004, seed: int = 0,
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
        self.back_off, self.slide_speed = float(back_off), float(slide_speed)
        self.lift_step = float(lift_step)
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
                "x": [None] * b}

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        state = td.get(keys.STATE_KEY)  # [*B, 200]
        batch = state.shape[:-1]
        state = state.reshape(-1, state.shape[-1])  # [b, 200]
        b = state.shape[0]
        native = self.embodiment.from_unified(state, strict=False, validate=False)  # [b, D]
        cells = td.get(self.native_key).reshape(b, -1)  # [b, 1062] raw counts
        # the weaker of the two sides of the pinch: the chip is felt between both
        counts = torch.minimum(cells[:, _INDEX_CELLS].sum(-1), cells[:, _THUMB_CELLS].sum(-1))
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
            hand = [0.0, 0.0, 0.0, index, self.thumb[1], self.thumb[0]]
            action[i, self._unified_hand] = torch.tensor(hand)
        td.set(keys.ACTION_KEY, action.reshape(*batch, -1))
        return td

    def _pinch_goal(self, xy, z: float) -> list[float]:
        """The tcp target that puts the pinch point at ``(*xy, z)`` (root frame)."""
        dx, dy, dz = PINCH_IN_TCP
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
            if counts >= self.pinch_counts:  # pinched: hold just past where the finger is
                s["index"][i] = max(self.max_close, index_q - self.squeeze)
                s["felt"][i], s["phase"][i] = True, _LIFT
            elif s["index"][i] <= self.max_close:  # nothing felt down to the lowest target
                s["phase"][i] = _LIFT
            else:  # slower once the chip is touched
                speed = self.close_speed / (3.0 if counts >= self.contact_counts else 1.0)
                s["index"][i] = max(self.max_close, s["index"][i] - speed)
            return goal, s["index"][i]
        index = s["index"][i]
        high = self._pinch_goal(self.plate, self.carry_height)
        if phase == _LIFT:
            goal = [*tcp[:2], high[2]]
            if tcp[2] > high[2] - 5e-3:
                s["phase"][i] = _CARRY
            return self._toward(tcp, goal, self.lift_step), index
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
            s["index"][i] = min(self.open_index, index + 0.05)
            if s["index"][i] >= self.open_index:
                s["phase"][i] = _AWAY
            return low, s["index"][i]
        return self._toward(tcp, high), self.open_index

    def _toward(self, tcp: list[float], goal: list[float], step: float | None = None):
        """A target at most ``step`` (default ``max_step``) from ``tcp`` toward ``goal``."""
        d = [g - t for g, t in zip(goal, tcp)]
        n = max(1e-9, sum(x * x for x in d) ** 0.5)
        k = min(1.0, (self.max_step if step is None else step) / n)
        return [t + k * x for t, x in zip(tcp, d)]


def _near(a: list[float], b: list[float], tol: float) -> bool:
    return all(abs(x - y) < tol for x, y in zip(a, b))
