"""A scripted TactilePlugInAxial-v1 expert that inserts by touch (search and correct on contact).

It reads the privileged plug / goal poses (``info``): the oracle of the former PlugIn design, where
the plug starts on the socket's axis; TactilePlugIn-v1's expert
(:class:`~ttp_rl.envs.experts.plug_in.PlugInExpert`) reads observations only.

The expert sees the socket through a noisy estimate (a camera's error, ``estimate_noise`` metres
per lateral axis, drawn once per episode). By default it is 0.25 mm, half the task's default
clearance: some first pushes jam the pins on the socket face, while the demos' lateral moves stay
small enough for a learned policy to reproduce. (With 1 mm and a shorter post-training, the
post-trained policy drifted 1-6 mm sideways, moves no observation explains, and jammed in every
episode.) It servoes the plug (privileged plug pose, as the task's state observation gives) to a
pre-insertion pose, then pushes along the socket axis; when the gel pads feel the jam (the
tangential load on the pads rises by ``jam_shear`` N over its value at the start of the push
while the plug does not advance), it backs off and retries at the next offset of a Vogel spiral
around its estimate; once the pins are in, it pushes home.

It is a TensorDict module for ``ManiSkillTactileEnv`` wrapped by ``UnifiedActionTransform``
(``control_mode="pd_ee_pose"``): it reads the unified state, the pads' forces and the plug /
goal poses from ``("info", ...)``, and the ``is_init`` flag of :class:`~torchrl.envs.InitTracker`,
and writes the unified action ``[*B, 200]``.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttp_rl import keys

__all__ = ["PlugInAxialExpert"]

_APPROACH, _INSERT, _BACKOFF, _HOME = 0, 1, 2, 3
_GOLDEN = math.pi * (3 - math.sqrt(5))


def _rc():
    from ttp_rl.envs.transforms import _rc as rc

    return rc()


class PlugInAxialExpert(TensorDictModuleBase):
    """Scripted touch-driven insertion policy for TactilePlugInAxial-v1.

    Keyword Args:
        estimate_noise: std (m) of the socket estimate's lateral / vertical error.
        pre_insert: plug origin's distance before the goal at the approach pose (m).
        push_speed: insertion advance per step (m).
        jam_shear: rise of the pads' tangential load (N) that means "jammed".
        search_step: spacing of the spiral search (m).
        retreat: plug origin's position in the goal frame while moving between retries (m; the
            16 mm pins' tips are then 1.5 mm before the socket face).
        max_step: largest tcp translation per step (m).
        seed: seed of the estimate noise.
        embodiment: the embodiment whose unified state / action it uses.
        eef_reference: the unified eef rotation is relative to the gripper-down reference
            (``make_tactile_env(eef_reference=True)``, the default; see
            :func:`ttp_rl.envs.transforms.eef_rotation_to_reference`).
    """

    def __init__(
        self,
        *,
        estimate_noise: float = 0.25e-3,
        pre_insert: float = 0.02,
        push_speed: float = 3.0e-3,
        jam_shear: float = 2.0,
        search_step: float = 5.0e-4,
        retreat: float = -0.0175,
        max_step: float = 0.01,
        seed: int = 0,
        embodiment: str = "franka_gripper",
        eef_reference: bool = True,
    ) -> None:
        super().__init__()
        from ttp_rl.spaces.embodiments import get_embodiment

        self.embodiment = get_embodiment(embodiment)
        self.estimate_noise, self.pre_insert = float(estimate_noise), float(pre_insert)
        self.push_speed, self.jam_shear = float(push_speed), float(jam_shear)
        self.search_step, self.max_step = float(search_step), float(max_step)
        self.retreat = float(retreat)
        self.eef_reference = bool(eef_reference)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.in_keys = [
            keys.STATE_KEY,
            (keys.ENV_INFO_KEY, "plug_pose"),
            (keys.ENV_INFO_KEY, "goal_pose"),
            (keys.ENV_INFO_KEY, "pad_force"),
            "is_init",
        ]
        self.out_keys = [keys.ACTION_KEY]
        self._state: dict[str, torch.Tensor] | None = None

    def _reset_where(self, init: torch.Tensor, b: int) -> None:
        if self._state is None or self._state["phase"].shape[0] != b:
            self._state = {
                "phase": torch.zeros(b, dtype=torch.long),
                "s": torch.zeros(b),
                "offset": torch.zeros(b, 2),
                "tries": torch.zeros(b, dtype=torch.long),
                "shear0": torch.zeros(b),
                "wait": torch.zeros(b, dtype=torch.long),
            }
            init = torch.ones(b, dtype=torch.bool)
        st = self._state
        n = int(init.sum())
        if n:
            st["phase"][init] = _APPROACH
            st["s"][init] = -self.pre_insert
            st["offset"][init] = torch.randn(n, 2, generator=self.generator) * self.estimate_noise
            st["tries"][init] = 0
            st["wait"][init] = 0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        rc = _rc()
        batch = tensordict.batch_size
        td = tensordict.reshape(-1) if len(batch) else tensordict.unsqueeze(0)
        b = td.shape[0]
        state = td.get(keys.STATE_KEY)  # [b, 200]
        native = self.embodiment.from_unified(state, strict=False, validate=False)  # [b, 14]
        if self.eef_reference:
            from ttp_rl.envs.transforms import eef_rotation_from_reference

            native = native.clone()
            native[:, 10:13] = eef_rotation_from_reference(native[:, 10:13])
        plug = td.get((keys.ENV_INFO_KEY, "plug_pose"))  # [b, 7]
        goal = td.get((keys.ENV_INFO_KEY, "goal_pose"))  # [b, 7]
        shear = td.get((keys.ENV_INFO_KEY, "pad_force"))[..., 1:].norm(dim=-1).sum(-1)  # [b]
        init = td.get("is_init", torch.zeros(b, 1, dtype=torch.bool)).reshape(b)
        self._reset_where(init, b)
        st = self._state

        # plug pose in the (estimated) goal frame
        g_q = goal[:, 3:]
        g_inv = rc.quaternion_invert(g_q)
        rel_p = rc.quaternion_apply(g_inv, plug[:, :3] - goal[:, :3])  # [b, 3]
        depth = rel_p[:, 0]  # 0 when fully inserted
        lateral = rel_p[:, 1:] - st["offset"]  # where the expert believes it is (estimate)

        # phase machine
        phase, s = st["phase"], st["s"]
        aligned = (lateral - self._search(st["tries"])).norm(dim=-1) < 5e-4
        close = (depth - s).abs() < 1.0e-3
        go = (phase == _APPROACH) & aligned & close
        st["shear0"] = torch.where(go, shear, st["shear0"])
        phase = torch.where(go, torch.full_like(phase, _INSERT), phase)
        pushing = phase == _INSERT
        jammed = pushing & (shear - st["shear0"] > self.jam_shear) & (s - depth > 2.5e-3)
        inside = depth > -self.pre_insert + 0.012  # pins past the face (pins are 16 mm long)
        home = pushing & inside & (s - depth < 2.5e-3) & (depth > -0.01)
        phase = torch.where(jammed, torch.full_like(phase, _BACKOFF), phase)
        phase = torch.where(home, torch.full_like(phase, _HOME), phase)
        st["tries"] = st["tries"] + jammed.long()
        back = phase == _BACKOFF
        st["wait"] = torch.where(back, st["wait"] + 1, torch.zeros_like(st["wait"]))
        done_back = back & ((depth - self.retreat).abs() < 1e-3)
        phase = torch.where(done_back, torch.full_like(phase, _APPROACH), phase)
        s = torch.where(phase == _INSERT, torch.minimum(s + self.push_speed, depth + 4e-3), s)
        s = torch.where(phase == _BACKOFF, torch.full_like(s, self.retreat), s)
        first = (phase == _APPROACH) & (st["tries"] == 0)
        s = torch.where(first, torch.full_like(s, -self.pre_insert), s)
        s = torch.where((phase == _APPROACH) & ~first, torch.full_like(s, self.retreat), s)
        s = torch.where(phase == _HOME, torch.full_like(s, 0.002), s)
        st["phase"], st["s"] = phase, s

        # desired plug pose in the goal frame -> tcp target (root frame)
        target_rel = torch.zeros(b, 3)
        target_rel[:, 0] = s
        target_rel[:, 1:] = st["offset"] + self._search(st["tries"])
        target_p = goal[:, :3] + rc.quaternion_apply(g_q, target_rel)  # [b, 3]
        tcp_p = native[:, 7:10]
        tcp_q = rc.axis_angle_to_quaternion(native[:, 10:13])
        # plug -> tcp offset as currently held; keep it, align the plug's orientation to the goal
        tcp_in_plug_q = rc.quaternion_multiply(rc.quaternion_invert(plug[:, 3:]), tcp_q)
        tcp_in_plug_p = rc.quaternion_apply(rc.quaternion_invert(plug[:, 3:]), tcp_p - plug[:, :3])
        want_q = rc.quaternion_multiply(g_q, tcp_in_plug_q)
        want_p = target_p + rc.quaternion_apply(g_q, tcp_in_plug_p)
        delta = want_p - tcp_p
        norm = delta.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        delta = delta * torch.clamp(self.max_step / norm, max=1.0)
        out = native.clone()
        out[:, 7:10] = tcp_p + delta
        out[:, 10:13] = rc.quaternion_to_axis_angle(want_q)
        if self.eef_reference:
            from ttp_rl.envs.transforms import eef_rotation_to_reference

            out[:, 10:13] = eef_rotation_to_reference(out[:, 10:13])
        out[:, 13] = 0.0  # gripper closed on the plug
        action = self.embodiment.to_unified(out, validate=False)  # [b, 200]
        tensordict.set(keys.ACTION_KEY, action.reshape(*batch, keys.ACTION_DIM))
        return tensordict

    def _search(self, tries: torch.Tensor) -> torch.Tensor:
        """Vogel-spiral offset ``[b, 2]`` (m) of the ``tries``-th retry (0 for the first try)."""
        k = tries.float()
        r = self.search_step * k.sqrt()
        a = k * _GOLDEN
        return torch.stack([r * a.cos(), r * a.sin()], dim=-1)
