"""A scripted TactilePlugIn-v1 expert that reads the grasp height from the pads' imprint.

It uses only what a policy observes: the unified state (the tcp pose in the robot root frame),
the gel pads' native imprint ``("observation", "tactile_native", "gel_pads")`` ``[2, 16, 12]``
and the ``is_init`` flag of :class:`~torchrl.envs.InitTracker`; no plug or socket pose. The
plug starts on the socket's axis as the nominal grasp would hold it, 3-6 cm in front of the
mouth, but held ``s`` higher in the hand (so ``s`` below the axis); the base's top edge crosses
the pads, and where it crosses tells ``s``:

1. hold ``settle`` steps with the gripper closed (the pads' first readings come after a step);
2. estimate ``s`` from the imprint: each pad's rows (row 0 at the finger base) are summed over
   their columns and divided by the fully covered rows' median (the last ``full_rows``), so the
   covered row count ``c`` is continuous (the edge row counts its covered fraction), averaged
   over the two pads; ``s_hat = h0 + h1 c + h2 c^2`` (``height_fit``, least squares on 60
   validation episodes, seeds 100-159: residual std 0.12 mm, max 0.24 mm, against the slots'
   0.5 mm clearance);
3. raise the tcp by ``s_hat`` and push along the tcp's x axis (the plug's axis: the start is on
   the socket's axis), ``push_speed`` per step, at most ``lead`` ahead of where the tcp has got.

With its touch zeroed (:class:`~ttp_rl.envs.evaluate.TouchZeroed`) it reads no imprint, takes
``s_hat = 0`` and pushes the plug ``s`` off the axis: it inserts only where the pins still catch
the slots (small ``|s|``; 19 of 100 test episodes per split, against 100 of 100 with touch).

Writes the unified action ``[*B, 200]`` (``pd_ee_pose`` through ``UnifiedActionTransform``, eef
rotation relative to the reference by default).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttp_rl import keys

__all__ = ["PlugInExpert", "imprint_coverage"]

GEL_PADS = keys.tactile_native_key("gel_pads")


def imprint_coverage(field: torch.Tensor, *, full_rows: int = 4) -> tuple[torch.Tensor,
                                                                          torch.Tensor]:
    """``(coverage [b], touched [b])`` of gel-pad imprints ``field [b, P, H, W]``.

    Per pad the row sums ``[b, P, H]`` over the median of its last ``full_rows`` rows (those the
    plug always covers), clamped to [0, 1] and summed: the covered rows, continuous; the mean over
    the pads. ``touched``: every pad's full rows are loaded (else the coverage is meaningless)."""
    rows = field.sum(-1)  # [b, P, H]
    full = rows[..., -full_rows:].median(-1).values  # [b, P]
    touched = (full > 1e-7).all(-1)  # [b]
    frac = (rows / full.clamp_min(1e-12).unsqueeze(-1)).clamp(0.0, 1.0)  # [b, P, H]
    return frac.sum(-1).mean(-1), touched


class PlugInExpert(TensorDictModuleBase):
    """Scripted TactilePlugIn-v1 policy: feel the grasp height, correct it, push.

    Keyword Args:
        height_fit: ``(h0, h1, h2)``: the grasp height deviation (m) as a quadratic of the
            imprint's covered rows.
        settle: steps held before reading the imprint.
        push_speed: advance along the plug's axis per step (m).
        lead: how far the push target may run ahead of the tcp (m).
        max_step: largest tcp translation per step (m).
        seed: unused (the expert is deterministic; kept for the task layer's signature).
        embodiment: the embodiment whose unified state / action it uses.
        eef_reference: the unified eef rotation is relative to the gripper-down reference.
    """

    def __init__(self, *, height_fit: tuple[float, float, float] = (1.0505e-2, -1.7578e-3,
                                                                    3.858e-5),
                 settle: int = 3, push_speed: float = 2.5e-3, lead: float = 5e-3,
                 max_step: float = 0.01, seed: int = 0, embodiment: str = "franka_gripper",
                 eef_reference: bool = True) -> None:
        super().__init__()
        from ttp_rl.spaces.embodiments import get_embodiment

        self.embodiment = get_embodiment(embodiment)
        self.height_fit = tuple(float(h) for h in height_fit)
        self.settle, self.push_speed = int(settle), float(push_speed)
        self.lead, self.max_step = float(lead), float(max_step)
        self.eef_reference = bool(eef_reference)
        self._pos = self.embodiment.field_slice("right_eef_position")
        self._rot = self.embodiment.field_slice("right_eef_rotation")
        self._grip = self.embodiment.field_slice("gripper")
        self.in_keys = [keys.STATE_KEY, GEL_PADS, "is_init"]
        self.out_keys = [keys.ACTION_KEY]
        self._st: dict[str, torch.Tensor] | None = None

    def _native(self, state: torch.Tensor) -> torch.Tensor:
        native = self.embodiment.from_unified(state, strict=False, validate=False)  # [b, D]
        if self.eef_reference:
            from ttp_rl.envs.transforms import eef_rotation_from_reference

            native = native.clone()
            native[:, self._rot] = eef_rotation_from_reference(native[:, self._rot])
        return native

    def _start(self, init: torch.Tensor, native: torch.Tensor) -> None:
        from ttp_rl.envs.transforms import _rc

        b = native.shape[0]
        if self._st is None or self._st["k"].shape[0] != b:
            self._st = {"k": torch.zeros(b, dtype=torch.long), "anchor": torch.zeros(b, 3),
                        "rot": torch.zeros(b, 3), "dir": torch.zeros(b, 3),
                        "s_hat": torch.zeros(b), "d": torch.zeros(b)}
            init = torch.ones(b, dtype=torch.bool)
        st = self._st
        if init.any():
            rot = native[:, self._rot]  # [b, 3] root-frame axis-angle
            axis = _rc().axis_angle_to_matrix(rot)[..., :, 0]  # [b, 3]: the tcp's x axis
            for name, value in (("anchor", native[:, self._pos]), ("rot", rot), ("dir", axis)):
                st[name] = torch.where(init[:, None], value, st[name])
            for name in ("k", "s_hat", "d"):
                st[name] = torch.where(init, torch.zeros_like(st[name]), st[name])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        td = tensordict.reshape(-1) if len(batch) else tensordict.unsqueeze(0)
        b = td.shape[0]
        native = self._native(td.get(keys.STATE_KEY))  # [b, D]
        init = td.get("is_init", torch.zeros(b, 1, dtype=torch.bool)).reshape(b)
        self._start(init, native)
        st = self._st
        k = st["k"]
        read = k == self.settle  # the imprint of the settled grasp
        if read.any():
            field = td.get(GEL_PADS)  # [b, 2, 16, 12]
            coverage, touched = imprint_coverage(field.reshape(b, *field.shape[-3:]))  # [b]
            h0, h1, h2 = self.height_fit
            s_hat = torch.where(touched, h0 + coverage * (h1 + h2 * coverage), torch.zeros(b))
            st["s_hat"] = torch.where(read, s_hat, st["s_hat"])
        start = st["anchor"].clone()
        start[:, 2] += st["s_hat"]  # the grasp height corrected: the plug on the socket's axis
        tcp = native[:, self._pos]  # [b, 3]
        pushing = k > self.settle
        progress = ((tcp - start) * st["dir"]).sum(-1)  # [b] how far the tcp has got
        d = torch.minimum(st["d"] + self.push_speed, progress.clamp_min(0.0) + self.lead)
        st["d"] = torch.where(pushing, d, st["d"])
        target = start + st["dir"] * st["d"].unsqueeze(-1)  # [b, 3]
        target = torch.where((k >= self.settle)[:, None], target, st["anchor"])
        delta = target - tcp
        scale = (self.max_step / delta.norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp(max=1.0)
        out = native.clone()
        out[:, self._pos] = tcp + delta * scale
        out[:, self._rot] = st["rot"]
        if self.eef_reference:
            from ttp_rl.envs.transforms import eef_rotation_to_reference

            out[:, self._rot] = eef_rotation_to_reference(out[:, self._rot])
        out[:, self._grip] = 0.0  # closed on the plug
        st["k"] = k + 1
        action = self.embodiment.to_unified(out, validate=False)  # [b, 200]
        tensordict.set(keys.ACTION_KEY, action.reshape(*batch, keys.ACTION_DIM))
        return tensordict
