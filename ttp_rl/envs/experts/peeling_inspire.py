"""A scripted Peeling-v1 expert: find the vegetable's top by touch, stroke it at a force held by
touch.

It reads only what a policy observes: the unified state (the tcp position in the robot's root
frame), the hand's cell arrays ``("observation", "tactile_native", "inspire_right")`` ``[*B,
1062]`` (raw counts; the held peeler's handle loads the palm array with the blade's force) and
``is_init``; it plans with the task's nominal geometry (:mod:`ttp_rl.envs.peeling_geometry`),
never an episode's draw. The force it feels is ``F = (S - S_0) / counts_per_newton``: the
arrays' summed counts ``S`` less their free-air value ``S_0`` read before each approach
(``counts_per_newton`` = 270: by still presses and strokes on seeds 100-101 the palm's counts
over 270 per newton read 0.92-1.0 of the blade's force from 1 to 12 N).

For each skin column ``theta_c`` (``columns`` of them over the grid's span, the top +-30 deg),
a stroke along the vegetable away from the robot, the hand rolled to the column:

1. *move*: over the column's pre-pose (``clear`` farther out: the roll to the new column swings
   the blade), then to it: the blade ``standoff`` outside the nominal surface for the
   first column; for the next ones, ``clear`` outside the surface the last contact implies (its
   depth read as the axis's offset along the top's normal, the radius nominal); read the
   free-air baseline there;
2. *approach*: along the column's inward normal, ``fast_speed`` per step down to ``gap``
   outside the expected surface (the next columns), then ``approach_speed`` (at most ``lead``
   ahead of the tcp), until ``F``
   exceeds ``touch_force`` (at most ``search`` past the nominal surface, within 1.5 times the
   steps that takes; else the nominal surface is taken for the contact);
3. *stroke*: along the axis at ``stroke_speed`` per step, the depth regulated so that ``F``
   stays at ``target_force`` (the band's middle): a proportional-integral step, ``gain`` m per
   newton of error plus the integral of ``integral_gain``, at most ``max_dz`` a step, never
   more than ``max_extra`` past the contact;
4. *retreat*: ``clear`` back out; the next column.

With its touch zeroed (:class:`~ttp_rl.envs.evaluate.TouchZeroed`) it feels no contact: where
the skin lies before its search's end, the blocked tcp holds the slow target back (``lead``) and
it presses there, still (no peel below ``min_speed``), until its step budget ends; then, and
where the skin lies farther, it strokes at the nominal surface's depth, its regulation (reading
zero) pushing ``max_extra`` deeper: it gouges where the vegetable is thick or high and strokes
the air where it is thin or low.

Writes the unified action ``[*B, 200]`` (``pd_ee_pose`` through ``UnifiedActionTransform``, the
eef rotation relative to the gripper-down reference).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttp_rl import keys
from ttp_rl.envs.peeling_geometry import (
    NOMINAL_LENGTH,
    NOMINAL_RADIUS,
    TOP_SKIN_THETA,
    VEGETABLE_AXIS,
    VEGETABLE_X,
    column_normal,
    hand_blade_tcp_position,
    hand_tcp_rotation,
)

__all__ = ["PeelingInspireExpert"]

_MOVE, _APPROACH, _STROKE, _RETREAT, _DONE = range(5)
_ROOT = np.array([-0.615, 0.0, 0.0])  # the robot base (world; the task's layout)


class PeelingInspireExpert(TensorDictModuleBase):
    """Scripted Peeling-v1 policy: find the skin by touch, stroke it in the force band.

    Keyword Args:
        columns: how many skin columns it strokes (evenly over the grid's span).
        counts_per_newton: the arrays' summed counts per newton of blade force.
        touch_force: the force (N) that means contact in the approach.
        target_force: the force (N) it holds while stroking.
        gain: depth correction per newton of force error (m; the proportional term).
        integral_gain: growth of the correction's integral per step and newton (m).
        max_dz: largest depth correction per step (m).
        max_extra: deepest press past the contact (m).
        standoff: the blade's distance outside the nominal surface before the first column (m).
        gap: its distance outside the expected surface where the next columns' approaches
            slow down (m).
        clear: how far it backs off the skin after a stroke, and moves to the next column
            (m; the hand's roll there swings the blade ~8 mm).
        search: how far past the nominal surface the approach looks for contact (m).
        approach_speed, stroke_speed: advance per step (m).
        fast_speed: the approach's advance per step until ``gap`` outside the expected skin
            (m).
        lead: how far the slow approach's target may run ahead of the tcp (m; the arm lags a
            moving target, and a contact felt late presses past the band: at 0.8 mm a step
            and a 1.5 mm lead the blade met the skin at 5.7-6.8 N within one step, gouging
            seeds 108 and 126; at 0.6 mm and 0.8 mm the peaks on seeds 101-126 were 3-3.9 N).
        margin: how far inside the nominal skin's ends the strokes start and end (m).
        alternate: stroke back and forth; by default every stroke runs away from the robot
            (the strokes toward it lost the contact for a substep or two and then pressed past
            6 N on the top column, seeds 104-105: the arm barely follows its depth target
            there).
        max_step: largest tcp translation per step while moving freely (m).
        seed: unused (deterministic; the task layer's signature).
        embodiment: the embodiment whose unified state / action it uses.
        sensor: the cell-array sensor's uid.
    """

    def __init__(self, *, columns: int = 3, counts_per_newton: float = 270.0,
                 touch_force: float = 0.6, target_force: float = 2.5, gain: float = 2e-4,
                 integral_gain: float = 1.5e-5, max_dz: float = 5e-4, max_extra: float = 0.004,
                 standoff: float = 0.022, gap: float = 0.004, clear: float = 0.015,
                 search: float = 0.02, approach_speed: float = 6e-4, fast_speed: float = 2e-3,
                 lead: float = 8e-4, stroke_speed: float = 0.003,
                 margin: float = 0.003, alternate: bool = False, max_step: float = 0.025,
                 seed: int = 0,
                 embodiment: str = "franka_inspire", sensor: str = "inspire_right") -> None:
        super().__init__()
        from ttp_rl.envs.transforms import _rc
        from ttp_rl.spaces.embodiments import get_embodiment

        if int(columns) < 1:
            raise ValueError(f"PeelingInspireExpert: columns must be >= 1, got {columns!r}")
        if not counts_per_newton > 0 or not 0 < touch_force < target_force:
            raise ValueError(f"PeelingInspireExpert: need counts_per_newton > 0 and 0 < "
                             f"touch_force < target_force; got {counts_per_newton!r}, "
                             f"{touch_force!r}, {target_force!r}")
        self.embodiment = get_embodiment(embodiment)
        self.cpn, self.touch_force = float(counts_per_newton), float(touch_force)
        self.target_force, self.gain = float(target_force), float(gain)
        self.integral_gain, self.max_dz = float(integral_gain), float(max_dz)
        self.max_extra, self.standoff, self.gap = float(max_extra), float(standoff), float(gap)
        self.search, self.approach_speed = float(search), float(approach_speed)
        self.clear, self.fast_speed, self.lead = float(clear), float(fast_speed), float(lead)
        self.stroke_speed, self.max_step = float(stroke_speed), float(max_step)
        self.alternate = bool(alternate)
        # the approach's step budget: its full search at approach_speed, and half as much again
        # for the arm's lag (a blocked tcp holds the slow target back, see ``lead``)
        self.max_approach = int(1.5 * (self.standoff + self.search) / self.approach_speed)
        t0, t1 = TOP_SKIN_THETA
        n = int(columns)
        self.thetas = [0.5 * (t0 + t1)] if n == 1 else [t0 + (t1 - t0) * i / (n - 1)
                                                        for i in range(n)]
        half = NOMINAL_LENGTH / 2 - float(margin)
        self.x_ends = (VEGETABLE_X - half, VEGETABLE_X + half)
        self.length = 2 * half
        self._rots = [_rc().matrix_to_axis_angle(torch.as_tensor(
            hand_tcp_rotation(th), dtype=torch.float32)[None])[0] for th in self.thetas]
        self.native_key = keys.tactile_native_key(sensor)
        self._pos = self.embodiment.field_slice("right_eef_position")
        self._rot = self.embodiment.field_slice("right_eef_rotation")
        self._hand = self.embodiment.field_slice("right_inspire")
        self.state_: list[dict] | None = None
        self.in_keys = [keys.STATE_KEY, self.native_key, "is_init"]
        self.out_keys = [keys.ACTION_KEY]

    @staticmethod
    def _fresh() -> dict:
        return {"phase": _MOVE, "col": 0, "a": 0.0, "contact": None, "z": 0.0, "integ": 0.0,
                "x": 0.0, "base": 0.0, "start": None, "shift": 0.0, "via": False, "n": 0}

    def _surface(self, col: int, shift: float) -> float:
        """The depth (m, along the inward normal from the pre-pose ``standoff`` outside the
        nominal surface) where column ``col`` meets a nominal-radius vegetable whose axis is
        ``shift`` off along the top's normal."""
        return self.standoff - shift * math.sin(self.thetas[col])

    def _pre(self, col: int, x: float, depth: float) -> np.ndarray:
        """``[3]`` the tcp (root frame) with the blade ``depth`` past column ``col``'s pre-pose
        (``standoff`` outside the nominal surface) at ``x`` along the axis."""
        p = hand_blade_tcp_position(x, self.thetas[col], self.standoff, NOMINAL_RADIUS,
                                    axis=VEGETABLE_AXIS)
        return p - column_normal(self.thetas[col]) * depth - _ROOT

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        from ttp_rl.envs.transforms import eef_rotation_to_reference

        state = tensordict.get(keys.STATE_KEY)  # [*B, 200]
        batch = state.shape[:-1]
        state = state.reshape(-1, state.shape[-1])
        b = state.shape[0]
        native = self.embodiment.from_unified(state, strict=False, validate=False)  # [b, 19]
        counts = tensordict.get(self.native_key).reshape(b, -1).sum(-1)  # [b] raw counts
        init = tensordict.get("is_init", torch.zeros(b, 1, dtype=torch.bool)).reshape(b)
        if self.state_ is None or len(self.state_) != b:
            self.state_ = [self._fresh() for _ in range(b)]
        out = native.clone()
        for i in range(b):
            if bool(init[i]):
                self.state_[i] = self._fresh()
            tcp = native[i, self._pos].double().numpy()
            goal, col = self._step(self.state_[i], tcp, float(counts[i]))
            out[i, self._pos] = torch.as_tensor(goal, dtype=out.dtype)
            out[i, self._rot] = self._rots[col]
        out[:, self._rot] = eef_rotation_to_reference(out[:, self._rot])
        out[:, self._hand] = 0.0  # open: the peeler is held by its joint
        action = self.embodiment.to_unified(out, validate=False)  # [b, 200]
        tensordict.set(keys.ACTION_KEY, action.reshape(*batch, keys.ACTION_DIM))
        return tensordict

    def _step(self, s: dict, tcp: np.ndarray, counts: float) -> tuple[np.ndarray, int]:
        """One env's next tcp target (root frame) and column, advancing its phase."""
        col = min(s["col"], len(self.thetas) - 1)
        forward = col % 2 == 0 or not self.alternate
        x0 = self.x_ends[0] if forward else self.x_ends[1]
        force = (counts - s["base"]) / self.cpn
        if s["phase"] == _MOVE:
            if s["start"] is None:  # where this column's approach begins
                s["start"] = self._surface(col, s["shift"]) - (self.standoff if col == 0
                                                               else self.gap)
            first = s["start"] if col == 0 else s["start"] + self.gap - self.clear
            if not s["via"]:  # first over the pre-pose, ``clear`` farther out
                goal = self._pre(col, x0, first - (self.clear if col else 0.0))
                s["via"] = bool(np.linalg.norm(goal - tcp) < 3e-3)
                return self._toward(tcp, goal), col
            goal = self._pre(col, x0, first)
            if np.linalg.norm(goal - tcp) < 2e-3:
                s["phase"], s["a"], s["base"], s["n"] = _APPROACH, first, counts, 0
            return self._toward(tcp, goal), col
        if s["phase"] == _APPROACH:
            inward = -column_normal(self.thetas[col])
            actual = float((tcp - self._pre(col, x0, 0.0)) @ inward)  # the tcp's depth now
            s["n"] += 1
            if force > self.touch_force or s["a"] >= self.standoff + self.search or \
                    s["n"] > self.max_approach:
                felt = force > self.touch_force
                s["contact"] = min(actual, s["a"]) if felt else self.standoff
                s["a"] = s["contact"]
                if felt:  # the axis's offset this contact implies (a nominal radius)
                    s["shift"] = (self.standoff - s["a"]) / math.sin(self.thetas[col])
                s["phase"], s["z"], s["integ"], s["x"] = _STROKE, s["contact"], 0.0, 0.0
            else:
                if s["a"] >= s["start"]:  # slowly, never far ahead of the tcp
                    s["a"] = min(s["a"] + self.approach_speed, max(s["a"], actual + self.lead))
                else:
                    s["a"] += min(self.fast_speed, s["start"] - s["a"])
            return self._pre(col, x0, s["a"]), col
        if s["phase"] == _STROKE:
            err = self.target_force - force  # > 0: too light, press deeper
            lim = self.max_dz
            s["integ"] = min(lim, max(-lim, s["integ"] + self.integral_gain * err))
            dz = min(lim, max(-lim, self.gain * err + s["integ"]))
            s["z"] = min(s["contact"] + self.max_extra, s["z"] + dz)
            s["x"] = min(self.length, s["x"] + self.stroke_speed)
            if s["x"] >= self.length:
                s["phase"] = _RETREAT
            x = x0 + (s["x"] if forward else -s["x"])
            return self._pre(col, x, s["z"]), col
        if s["phase"] == _RETREAT:
            x = self.x_ends[1] if forward else self.x_ends[0]
            goal = self._pre(col, x, s["z"] - self.clear)
            if np.linalg.norm(goal - tcp) < 2e-3:
                s["col"] += 1
                s["phase"] = _DONE if s["col"] >= len(self.thetas) else _MOVE
                s["start"], s["via"] = None, False
            return self._toward(tcp, goal), col
        return tcp, col  # done: hold

    def _toward(self, tcp: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """A target at most ``max_step`` from ``tcp`` toward ``goal``."""
        d = goal - tcp
        n = float(np.linalg.norm(d))
        return goal if n <= self.max_step else tcp + d * (self.max_step / n)
