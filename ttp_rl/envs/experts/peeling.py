"""A scripted PeelingGripper-v1 expert that finds the vegetable and holds the blade's force by
touch.

It reads only what a policy observes: the unified state (the tcp pose in the robot's root
frame), the gel pads' native imprint ``("observation", "tactile_native", "gel_pads")``
``[*B, 2, H, W]`` and ``is_init``; it plans with the task's nominal geometry
(:mod:`ttp_rl.envs.peeling_geometry`), never an episode's draw. The blade's normal force on the
vegetable pushes the held handle into one pad and off the other, so the pads' difference of
summed indentation, less its value in free air, is the blade force: ``F = (S_1 - S_0 - base) /
pad_gain`` (``pad_gain`` = 2.2e-3 m/N measured
by a static press on seed 100: 2.16-2.2e-3 from 3.9 to 6.1 N; the reading saturates near 7 N).

For each skin column ``theta_c`` (``columns`` of them over the grid's span), strokes alternating
in direction along the vegetable:

1. *move*: to the column's pre-pose, the blade ``standoff`` outside the nominal vegetable, the
   tcp rolled to ``theta_c``; read the free-air baseline there;
2. *approach*: advance along the column's inward normal, ``approach_speed`` per step, until the
   force exceeds ``touch_force`` (contact depth ``a``; at most ``standoff + search``, else ``a
   = standoff``: the nominal surface);
3. *stroke*: along the axis at ``stroke_speed`` per step with the blade ``a + press`` in,
   corrected by ``gain * (target_force - F)`` per step (the correction within ``+-max_corr``);
4. *retreat*: back to ``standoff`` outside; the next column.

With its touch zeroed (:class:`~ttp_rl.envs.evaluate.TouchZeroed`) it feels no contact: the
approach runs to its full search depth and the stroke presses at the nominal depth plus its
saturated correction, too deep where the vegetable is thick or near, in the air where it is
thin or far.

Writes the unified action ``[*B, 200]`` (``pd_ee_pose`` through ``UnifiedActionTransform``, the
eef rotation relative to the gripper-down reference by default).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttp_rl import keys
from ttp_rl.envs.peeling_geometry import (
    NOMINAL_LENGTH,
    NOMINAL_RADIUS,
    ROBOT_ROOT,
    SKIN_THETA,
    VEGETABLE_X,
    blade_tcp_position,
    column_normal,
    tcp_rotation,
)

__all__ = ["PeelingGripperExpert", "pad_difference"]

GEL_PADS = keys.tactile_native_key("gel_pads")
_MOVE, _APPROACH, _STROKE, _RETREAT, _DONE = range(5)


def pad_difference(field: torch.Tensor) -> torch.Tensor:
    """``[b]``: pad 1's summed indentation less pad 0's, of gel-pad fields ``[b, 2, H, W]``."""
    sums = field.flatten(-2).sum(-1)  # [b, 2]
    return sums[:, 1] - sums[:, 0]


class PeelingGripperExpert(TensorDictModuleBase):
    """Scripted PeelingGripper-v1 policy: find the skin by touch, stroke it in the force band.

    Keyword Args:
        columns: how many skin columns it strokes (evenly over the grid's span).
        pad_gain: pads' difference (m of summed indentation) per newton of blade force.
        touch_force: the force (N) that means contact in the approach.
        target_force: the force (N) it holds while stroking.
        press: how far past the contact it commands the blade (m; the arm and grip comply).
        gain: depth correction per newton of force error per step (m/N).
        max_corr: bound of the depth correction (m).
        standoff: the blade's distance outside the nominal vegetable before a column (m).
        search: how far past the nominal surface the approach looks for contact (m).
        approach_speed, stroke_speed: advance per step (m).
        lead: how far the stroke may run ahead of the tcp's progress along it (m).
        max_step: largest tcp translation per step (m).
        seed: unused (deterministic; the task layer's signature).
        embodiment: the embodiment whose unified state / action it uses.
        eef_reference: the unified eef rotation is relative to the gripper-down reference.
    """

    def __init__(self, *, columns: int = 3, pad_gain: float = 2.2e-3, touch_force: float = 1.0,
                 target_force: float = 2.5, press: float = 0.003, gain: float = 5e-4,
                 max_corr: float = 0.006, standoff: float = 0.02, search: float = 0.018,
                 approach_speed: float = 0.002, stroke_speed: float = 0.005, lead: float = 0.008,
                 max_step: float = 0.01, seed: int = 0, embodiment: str = "franka_gripper",
                 eef_reference: bool = True) -> None:
        super().__init__()
        from ttp_rl.spaces.embodiments import get_embodiment

        if columns < 1:
            raise ValueError(f"PeelingGripperExpert: columns must be >= 1, got {columns!r}")
        if not pad_gain > 0:
            raise ValueError(f"PeelingGripperExpert: pad_gain must be > 0, got {pad_gain!r}")
        self.embodiment = get_embodiment(embodiment)
        self.pad_gain, self.touch_force = float(pad_gain), float(touch_force)
        self.target_force, self.press = float(target_force), float(press)
        self.gain, self.max_corr = float(gain), float(max_corr)
        self.standoff, self.search = float(standoff), float(search)
        self.approach_speed, self.stroke_speed = float(approach_speed), float(stroke_speed)
        self.lead = float(lead)
        self.max_step, self.eef_reference = float(max_step), bool(eef_reference)
        t0, t1 = SKIN_THETA
        thetas = [t0 + (t1 - t0) * i / max(columns - 1, 1) for i in range(columns)]
        if columns == 1:
            thetas = [0.5 * (t0 + t1)]
        root = torch.tensor(ROBOT_ROOT, dtype=torch.float64)
        half = NOMINAL_LENGTH / 2
        # per column: its two ends' pre-poses (root frame), inward normal, rotation axis-angle
        ends, normals, rots = [], [], []
        from ttp_rl.envs.transforms import _rc

        for c, th in enumerate(thetas):
            xs = (VEGETABLE_X - half, VEGETABLE_X + half)
            if c % 2:
                xs = xs[::-1]  # strokes alternate in direction
            ends.append([torch.as_tensor(blade_tcp_position(x, th, self.standoff,
                                                            NOMINAL_RADIUS)) - root for x in xs])
            normals.append(torch.as_tensor(column_normal(th)))
            rots.append(_rc().matrix_to_axis_angle(torch.as_tensor(tcp_rotation(th))))
        self._ends = torch.stack([torch.stack(e) for e in ends]).float()  # [C, 2, 3]
        self._normals = torch.stack(normals).float()  # [C, 3]
        self._rots = torch.stack(rots).float()  # [C, 3]
        self._length = NOMINAL_LENGTH
        self._pos = self.embodiment.field_slice("right_eef_position")
        self._rot = self.embodiment.field_slice("right_eef_rotation")
        self._grip = self.embodiment.field_slice("gripper")
        self.in_keys = [keys.STATE_KEY, GEL_PADS, "is_init"]
        self.out_keys = [keys.ACTION_KEY]
        self._st: dict[str, torch.Tensor] | None = None

    def _start(self, init: torch.Tensor, b: int) -> None:
        names = ("phase", "col", "a", "contact", "corr", "x", "base")
        if self._st is None or self._st["phase"].shape[0] != b:
            self._st = {n: torch.zeros(b, dtype=torch.long if n in ("phase", "col")
                                       else torch.float32) for n in names}
            init = torch.ones(b, dtype=torch.bool)
        for n in names:
            self._st[n] = torch.where(init, torch.zeros_like(self._st[n]), self._st[n])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        td = tensordict.reshape(-1) if len(batch) else tensordict.unsqueeze(0)
        b = td.shape[0]
        native = self.embodiment.from_unified(td.get(keys.STATE_KEY), strict=False,
                                              validate=False)  # [b, D]
        init = td.get("is_init", torch.zeros(b, 1, dtype=torch.bool)).reshape(b)
        self._start(init, b)
        st = self._st
        field = td.get(GEL_PADS)
        diff = pad_difference(field.reshape(b, *field.shape[-3:]))  # [b]
        tcp = native[:, self._pos]  # [b, 3]
        col = st["col"].clamp(max=len(self._ends) - 1)
        start, end = self._ends[col, 0], self._ends[col, 1]  # [b, 3]
        inward = -self._normals[col]  # [b, 3]
        force = (diff - st["base"]) / self.pad_gain  # [b] (N)
        phase = st["phase"]
        # phase transitions, from this step's reading
        move = phase == _MOVE
        arrived = move & ((tcp - start).norm(dim=-1) < 2e-3)
        st["base"] = torch.where(arrived, diff, st["base"])
        appr = phase == _APPROACH
        felt = appr & (force > self.touch_force)
        limit = appr & ~felt & (st["a"] >= self.standoff + self.search)
        st["contact"] = torch.where(felt, st["a"], torch.where(limit, torch.full_like(
            st["a"], self.standoff), st["contact"]))
        stroke = phase == _STROKE
        corr = (st["corr"] + self.gain * (self.target_force - force)).clamp(-self.max_corr,
                                                                            self.max_corr)
        st["corr"] = torch.where(stroke, corr, st["corr"])
        along = (end - start) / self._length  # [b, 3] unit along the stroke
        progress = ((tcp - start) * along).sum(-1)  # [b] how far the tcp has got
        x = torch.minimum(st["x"] + self.stroke_speed, progress.clamp_min(0.0) + self.lead)
        st["x"] = torch.where(stroke, x, st["x"])
        finished = stroke & (st["x"] >= self._length)
        ret = phase == _RETREAT
        back = ret & (st["a"] <= 0)
        st["a"] = torch.where(appr & ~felt & ~limit, st["a"] + self.approach_speed, st["a"])
        st["a"] = torch.where(ret, (st["a"] - 3e-3).clamp_min(0.0), st["a"])
        st["a"] = torch.where(finished, st["contact"] + self.press + st["corr"], st["a"])
        new = torch.where(arrived, _APPROACH, phase)
        new = torch.where(felt | limit, _STROKE, new)
        new = torch.where(finished, _RETREAT, new)
        nxt = st["col"] + 1
        new = torch.where(back, torch.where(nxt >= len(self._ends), _DONE, _MOVE), new)
        st["col"] = torch.where(back, nxt, st["col"])
        for n in ("x", "corr"):
            st[n] = torch.where(back, torch.zeros_like(st[n]), st[n])
        st["phase"] = phase = new
        # the target of this step's phase
        col = st["col"].clamp(max=len(self._ends) - 1)
        start, end = self._ends[col, 0], self._ends[col, 1]
        inward = -self._normals[col]
        along = (end - start) / self._length  # [b, 3] unit along the stroke
        depth = torch.where(phase == _STROKE, st["contact"] + self.press + st["corr"], st["a"])
        x = torch.where(phase == _MOVE, torch.zeros_like(st["x"]), st["x"].clamp(
            max=self._length))
        target = start + along * x[:, None] + inward * depth[:, None]  # [b, 3]
        target = torch.where((phase == _DONE)[:, None], tcp, target)
        delta = target - tcp
        scale = (self.max_step / delta.norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp(max=1.0)
        out = native.clone()
        out[:, self._pos] = tcp + delta * scale
        out[:, self._rot] = self._rots[col]
        if self.eef_reference:
            from ttp_rl.envs.transforms import eef_rotation_to_reference

            out[:, self._rot] = eef_rotation_to_reference(out[:, self._rot])
        out[:, self._grip] = 0.0  # closed on the handle
        action = self.embodiment.to_unified(out, validate=False)  # [b, 200]
        tensordict.set(keys.ACTION_KEY, action.reshape(*batch, keys.ACTION_DIM))
        return tensordict

