"""3-axis fingertip force sensors (DexBotic-like; ManiSkill's ``allegro_hand_right_touch`` FSR
links are the bundled analogue).

:class:`FingertipForceSensor` is a ManiSkill-style sensor (config dataclass, ``capture`` /
``get_obs`` / ``get_params``) over the contacts of one step (the task's
:class:`~ttp_rl.envs.sensors.TactileSensors` reads them once for all its sensors). Each pad is
one fingertip: its link (all of the link's collision shapes, or its ``shape_index``-th) and its
frame (``normal``, ``u_axis``, ``v = normal x u``, in the link frame). A fingertip reads the net
force its link receives from this step's contacts: each loaded point's impulse / timestep with
the sign of the force ON the fingertip by the other body (points with a separation above
``max_separation`` are speculative and ignored; anything that touches the link counts, the
pad's ``origin`` and ``size`` only describe it). The sensor's frame is ``(u, v, normal)``: the
reading is ``(f . u, f . v, -f . normal)`` for the force ``f`` on the fingertip, so component 2
is the normal force, >= 0 when the fingertip is pressed (the default ``normal_axis=2`` of
:class:`~ttp_rl.spaces.tactile_robot.FingertipForceProjector`, which reads it).

The read-out: Gaussian noise of ``noise_std * max_force`` per component (seeded by
:meth:`FingertipForceSensor.reset`), then each component is held to the sensor's range
``[-max_force, max_force]`` (N): a real 3-axis sensor's output saturates at its range, and a
reading at the limit is that behaviour, as :class:`~ttp_rl.envs.gel_pad.PiezoArrayModel` and
:class:`~ttp_rl.envs.gel_pad.GelPadModel` hold theirs to ``[0, saturation]``. The env's native
spec is that range (``signed``: ``[-saturation, saturation]``). The unsaturated simulator force
stays in ``force_rows`` for the task's metrics. No load and no noise: exactly zero.

PhysX limitation (SAPIEN 3 CPU contacts): a contact point's impulse lies along its contact
normal (no friction impulse is reported), so the tangential components ``u`` and ``v`` come only
from the normals' directions across the points (a curved or tilted contact), never from
friction: a body held by friction on a slope reads only the normal part of its weight, and a
fingertip dragged along a flat surface reads no shear. ``link.get_net_contact_forces()`` sums
the same impulses and has the same limit.

Native readings (``get_obs``; the leading 1 is ManiSkill's env batch):

- ``field``: float32 ``[1, n_fingers, 3]``: per pad ``(u, v, normal)`` (N), saturated, noisy;
- ``force``: float32 ``[1, n_fingers, 3]``: the simulator's net force per pad in the order
  ``(normal, u, v)`` of the other sensors' ``force`` (normal > 0 pressing), unsaturated;
- ``num_points``: long ``[1, n_fingers]``: loaded contact points on each fingertip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ttp_rl.envs.vulkan import import_sapien

import_sapien()  # before mani_skill imports sapien

from mani_skill.sensors.base_sensor import BaseSensor, BaseSensorConfig  # noqa: E402

from ttp_rl.envs.contact_forces import loaded_points, world_to_pad  # noqa: E402
from ttp_rl.envs.pads import TactilePadConfig, pad_shapes  # noqa: E402

__all__ = ["FingertipForceSensorConfig", "FingertipForceSensor"]


@dataclass
class FingertipForceSensorConfig(BaseSensorConfig):
    """Configuration of a :class:`FingertipForceSensor`.

    Args:
        uid: sensor name.
        pads: one per fingertip, in the order of the reading's ``n_fingers`` axis: its link and
            frame (``normal`` out of the fingertip's sensing side, ``u_axis`` across it). A pad's
            ``name`` is its finger (``"index"``, ... of :data:`ttp_rl.spaces.taxels.FINGERS`)
            where the projector's ``finger_names`` are not given
            (:func:`ttp_rl.envs.sensors.make_projector`). A fingertip reads its pad's link only:
            where a hand splits a fingertip into several links (ManiSkill's allegro touch hand:
            the tip's mesh and its FSR box), the load on the others is not read.
        max_force: the range of each component (N): the modelled 3-axis sensor's full scale
            (take it from its datasheet; 20 N by default, the tens of newtons small fingertip
            force sensors span).
        noise_std: read-out noise per component as a fraction of ``max_force``.
        max_separation: points with a larger separation (m) are speculative and ignored.
        min_impulse: points with a smaller impulse (N s, 1-norm) are ignored.
        seed: seed of the noise generator (reseeded by :meth:`FingertipForceSensor.reset`).
    """

    pads: tuple[TactilePadConfig, ...] = ()
    max_force: float = 20.0
    noise_std: float = 0.0
    max_separation: float = 5.0e-4
    min_impulse: float = 1.0e-9
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.pads:
            raise ValueError(f"sensor {self.uid!r}: needs at least one fingertip pad")
        if not self.max_force > 0 or not self.noise_std >= 0:
            raise ValueError(f"sensor {self.uid!r}: need max_force > 0 and noise_std >= 0, got "
                             f"{self.max_force!r}, {self.noise_std!r}")


class FingertipForceSensor(BaseSensor):
    """Net contact force per fingertip in its frame, as a 3-axis force sensor reads it.

    Args:
        config: the sensor configuration.
        scene: the ManiSkill scene (CPU physics, one sub-scene).
        articulation: the ManiSkill articulation carrying the fingertips.

    Per-step views for the env and the task (no copies): ``field`` / ``field_np`` (``[1,
    n_fingers, 3]``, ``(u, v, normal)``), ``force_rows`` ``[n_fingers, 3]`` (``(normal, u,
    v)``, unsaturated), ``normal_force`` (``n_fingers`` floats), ``force_finite``,
    ``rest_contacts`` (the step's contacts on no fingertip). ``signed``: the reading spans
    ``[-saturation, saturation]``.
    """

    signed = True

    def __init__(self, config: FingertipForceSensorConfig, scene, articulation) -> None:
        super().__init__(config)
        self.scene, self.articulation = scene, articulation
        # per pad its axes (n, u, v) in the link frame, as world_to_pad takes them
        self._axes = [(tuple(map(float, p.normal)), tuple(map(float, p.u_axis)),
                       tuple(np.cross(p.normal, p.u_axis).tolist())) for p in config.pads]
        self.num_fingers = len(config.pads)
        self._inv_dt = 1.0 / float(scene.timestep)
        self._min_force = config.min_impulse * self._inv_dt  # (N) a loaded point's least force
        self.saturation = float(config.max_force)  # the range's bound (the env's spec)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.setup()

    def setup(self) -> None:
        """Find the fingertips' link components (at construction / scene reconfiguration); a
        pad on a missing link raises ``KeyError`` naming it (:func:`pad_shapes`)."""
        self._components, self._pad_of, self._keep = pad_shapes(
            self.uid, self.articulation, self.config.pads)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Zero the readings and reseed the noise (``seed`` defaults to the config's)."""
        self.generator.manual_seed(self.config.seed if seed is None else int(seed))
        n = self.num_fingers
        self.field_np = np.zeros((1, n, 3), np.float32)  # [1, n_fingers, 3]
        self._field = torch.from_numpy(self.field_np)
        self.force_rows = torch.zeros(n, 3)  # [n_fingers, 3]
        self.normal_force = [0.0] * n
        self.force_finite = True
        self._counts = [0] * n
        self.rest_contacts = []

    def capture(self, contacts=None) -> None:
        """Read one step's contacts (``scene.px.get_contacts()`` if not given) into forces."""
        if contacts is None:
            contacts = self.scene.px.get_contacts()
        n = self.num_fingers
        net = [[0.0, 0.0, 0.0] for _ in range(n)]  # per fingertip (world, N, on it)
        counts = [0] * n
        rest = []
        pad_of, inv_dt, cfg = self._pad_of, self._inv_dt, self.config
        for contact in contacts:
            s0, s1 = contact.shapes
            hit = pad_of.get(id(s0))
            sign = inv_dt  # impulses are on the contact's first body
            if hit is None:
                hit, sign = pad_of.get(id(s1)), -inv_dt
                if hit is None:
                    rest.append(contact)
                    continue
            # (a NaN point is kept: the reading turns non-finite and the env sees the fault)
            loaded, (fx, fy, fz) = loaded_points(contact.points, sign, cfg.max_separation,
                                                 self._min_force)
            count = len(loaded)
            if not count:
                continue
            for i in hit:
                acc = net[i]
                acc[0], acc[1], acc[2] = acc[0] + fx, acc[1] + fy, acc[2] + fz
                counts[i] += count
        rows = [[0.0, 0.0, 0.0] for _ in range(n)]  # per fingertip (normal, u, v)
        for i in range(n):
            if counts[i]:  # the link's pose is read for the loaded fingertips only
                q = self._components[i].entity_pose.q.tolist()  # (w, x, y, z) link -> world
                fn, fu, fv = world_to_pad(q, self._axes[i], tuple(net[i]))
                rows[i] = [-fn, fu, fv]  # pressing: f points into the pad, -f . n > 0
        force = np.array(rows, np.float32)  # [n_fingers, 3] (normal, u, v)
        if any(counts) or cfg.noise_std > 0:
            field_np = force[None][:, :, [1, 2, 0]]  # [1, n_fingers, 3] (u, v, normal), a copy
            if cfg.noise_std > 0:
                noise = torch.randn(field_np.shape, generator=self.generator)  # [1, n, 3]
                field_np += noise.numpy() * np.float32(cfg.noise_std * cfg.max_force)
            # the sensor's range (NaN stays NaN for the env's check)
            np.minimum(field_np, np.float32(cfg.max_force), out=field_np)
            np.maximum(field_np, np.float32(-cfg.max_force), out=field_np)
        else:
            field_np = np.zeros((1, n, 3), np.float32)  # no load, no noise: exactly zero
        self.field_np, self._field = field_np, torch.from_numpy(field_np)
        self.force_rows = torch.from_numpy(force)
        self.normal_force = force[:, 0].tolist()
        self.force_finite = math.isfinite(float(force.sum()))
        self._counts, self.rest_contacts = counts, rest

    @property
    def field(self) -> torch.Tensor:
        """The last reading ``[1, n_fingers, 3]`` (N, ``(u, v, normal)``)."""
        return self._field

    def get_obs(self, **kwargs) -> dict[str, torch.Tensor]:
        """``field [1, n, 3]``, ``force [1, n, 3]``, ``num_points [1, n]``."""
        return {"field": self._field, "force": self.force_rows[None],
                "num_points": torch.tensor([self._counts], dtype=torch.long)}

    def get_params(self) -> dict[str, torch.Tensor]:
        """Static parameters: the fingertips and the range (N)."""
        return {"num_fingers": torch.tensor(self.num_fingers),
                "saturation": torch.tensor(self.saturation)}

    def get_images(self) -> torch.Tensor:
        """The normal forces as a grey-scale uint8 strip ``[1, 1, n_fingers, 3]``."""
        f = (self._field[..., 2] / self.saturation).clamp(0, 1)  # [1, n]
        return (f * 255).to(torch.uint8)[:, None, :, None].expand(1, 1, self.num_fingers, 3)
