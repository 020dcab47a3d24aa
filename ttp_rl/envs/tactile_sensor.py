"""A contact-based tactile sensor for ManiSkill / SAPIEN (CPU physics).

In the style of :mod:`mani_skill.sensors.base_sensor`: a config dataclass and a sensor with
``setup`` / ``capture`` / ``get_obs`` / ``get_params`` / ``get_images``. Each control step the
owning task calls :meth:`ContactTactileSensor.capture` (ttp_rl's tasks do it in
``_after_control_step``); it reads ``scene.px.get_contacts()``, keeps the points that touch one of
the sensor's links and are not speculative (non-zero impulse, separation below a tolerance),
expresses them in each pad's frame and turns them into the embodiment's native taxel readings
with :class:`~ttp_rl.envs.gel_pad.GelPadModel` (visuo-tactile pads) or
:class:`~ttp_rl.envs.gel_pad.PiezoArrayModel` (piezoresistive arrays).

Native readings (``get_obs``):

- ``field``: float ``[1, P, H, W]`` indentation (m, gel pads) or pressure (Pa, arrays) per taxel;
- ``force``: float ``[1, P, 3]`` net contact force on each pad's link in the pad frame
  ``(normal, u, v)``; normal > 0 presses into the pad;
- ``num_points``: long ``[1, P]`` contact points read on each pad's sensing area.

The leading 1 is ManiSkill's env batch (CPU physics runs one env per process). The projection
into the unified 351-taxel space is the embodiment's (:mod:`ttp_rl.spaces.tactile`) and happens
in :class:`~ttp_rl.envs.env.ManiSkillTactileEnv`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ttp_rl.envs.vulkan import import_sapien

import_sapien()  # before mani_skill imports sapien

from mani_skill.sensors.base_sensor import BaseSensor, BaseSensorConfig  # noqa: E402

from ttp_rl.envs.gel_pad import GelPadModel, PiezoArrayModel, pad_grid  # noqa: E402

__all__ = [
    "TactilePadConfig",
    "ContactTactileSensorConfig",
    "ContactTactileSensor",
    "panda_gel_pads",
]


@dataclass(frozen=True)
class TactilePadConfig:
    """One sensing surface rigidly attached to a link.

    Args:
        link_name: the articulation link that carries the pad.
        origin: pad centre in the link frame (m), on the sensing surface.
        normal: outward unit normal of the surface in the link frame (points at what it touches).
        u_axis: unit in-plane axis in the link frame (the grid's columns run along it); the
            ``v`` axis is ``normal x u``.
        size: extent ``(u, v)`` of the sensing area (m).
        thickness_tol: points farther than this from the surface plane (m) are not on the pad
            (contacts on other faces of the link).
        shape_index: index of the link's collision shape that carries the pad (``None``: all of
            the link's shapes); contacts on other shapes are not sensed.
    """

    link_name: str
    origin: tuple[float, float, float]
    normal: tuple[float, float, float]
    u_axis: tuple[float, float, float]
    size: tuple[float, float]
    thickness_tol: float = 2.0e-3
    shape_index: int | None = None


def panda_gel_pads() -> tuple[TactilePadConfig, TactilePadConfig]:
    """The Franka (panda) fingers' inner faces as DM-Tac-like gel pads: (left, right).

    Geometry from the panda_v2 URDF bundled with ManiSkill: the fingertip collision box (the
    finger link's 4th shape) spans
    ``x in +-8.75 mm``, ``z in 45.25 +- 9.25 mm`` and its inner face lies on ``y = 0`` of each
    finger frame (normal ``-y`` on the left finger, ``+y`` on the right one). Pad 0 (left finger)
    is mapped to the thumb, pad 1 (right finger) to the index finger by the gripper projector.
    """
    common = dict(origin=(0.0, 0.0, 0.04525), size=(0.0175, 0.0185), shape_index=3)
    # v = normal x u runs from the finger's base to its tip on both pads (row 0 at the base)
    return (
        TactilePadConfig(
            "panda_leftfinger", normal=(0.0, -1.0, 0.0), u_axis=(1.0, 0.0, 0.0), **common
        ),
        TactilePadConfig(
            "panda_rightfinger", normal=(0.0, 1.0, 0.0), u_axis=(-1.0, 0.0, 0.0), **common
        ),
    )


@dataclass
class ContactTactileSensorConfig(BaseSensorConfig):
    """Configuration of a :class:`ContactTactileSensor` (a ManiSkill ``BaseSensorConfig``).

    Args:
        uid: sensor name.
        pads: the sensing surfaces, in the order of the native ``P`` axis.
        kind: ``"gripper_gel_pad"`` (indentation, :class:`GelPadModel`) or ``"piezo_array"``
            (pressure, :class:`PiezoArrayModel`).
        grid: ``(H, W)`` taxels per pad.
        model_kwargs: extra keyword arguments of the field model (``sigma``, ``max_depth``,
            ``young_modulus``, ``thickness``, ``max_pressure``).
        noise_std: read-out noise as a fraction of the saturation value (0 = noiseless).
        max_separation: points with a larger separation (m) are speculative and ignored.
        min_impulse: points with a smaller impulse norm (N s) are ignored.
        patch_reach: taxels within this distance (m) of a touching box share its load.
        shear_from_dynamics: reconstruct the tangential pad forces from the held body's
            momentum balance (PhysX reports no friction impulses).
        control_dt: time between two captures (s), for the held body's acceleration.
        cache_tol: a pad's patch weights against a box are reused while their relative pose
            moves less than this (m, and rad in the rotation matrix's entries).
        gravity: the scene's gravity (m/s^2).
        seed: seed of the noise generator (reseeded by :meth:`ContactTactileSensor.reset`).
    """

    pads: tuple[TactilePadConfig, ...] = ()
    kind: str = "gripper_gel_pad"
    grid: tuple[int, int] = (16, 12)
    model_kwargs: dict = field(default_factory=dict)
    noise_std: float = 0.0
    max_separation: float = 5.0e-4
    min_impulse: float = 1.0e-9
    patch_reach: float = 1.0e-3
    shear_from_dynamics: bool = True
    control_dt: float = 0.05
    cache_tol: float = 2.0e-5
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("gripper_gel_pad", "piezo_array"):
            raise ValueError(
                f"sensor {self.uid!r}: kind {self.kind!r} must be 'gripper_gel_pad' or "
                "'piezo_array'"
            )
        if not self.pads:
            raise ValueError(f"sensor {self.uid!r}: needs at least one pad")
        sizes = {p.size for p in self.pads}
        if len(sizes) != 1:
            raise ValueError(f"sensor {self.uid!r}: all pads must share one size, got {sizes}")


class ContactTactileSensor(BaseSensor):
    """Tactile readings from SAPIEN contacts on an articulation's links.

    Args:
        config: the sensor configuration.
        scene: the ManiSkill scene (``ManiSkillScene``, CPU physics, one sub-scene).
        articulation: the ManiSkill articulation that carries the pads (e.g. ``agent.robot``).

    """

    def __init__(self, config: ContactTactileSensorConfig, scene, articulation) -> None:
        super().__init__(config)
        self.scene = scene
        self.articulation = articulation
        pads = config.pads
        size = pads[0].size
        kwargs = dict(size=size, grid=config.grid, noise_std=config.noise_std)
        kwargs.update(config.model_kwargs)
        model_cls = GelPadModel if config.kind == "gripper_gel_pad" else PiezoArrayModel
        self.model = model_cls(**kwargs)
        self._frames = np.stack(
            [
                np.stack(
                    [
                        np.asarray(p.normal, np.float64),
                        np.asarray(p.u_axis, np.float64),
                        np.cross(p.normal, p.u_axis),
                    ]
                )
                for p in pads
            ]
        )  # [P, 3 (n, u, v), 3]
        self._origins = np.asarray([p.origin for p in pads], np.float64)  # [P, 3]
        self._uv = pad_grid(size, config.grid).numpy()  # [HW, 2]
        self._taxels = self._origins[:, None] + np.einsum(
            "kc,pcj->pkj", self._uv, self._frames[:, 1:]
        )  # [P, HW, 3] taxel centres in the link frames
        self.generator = torch.Generator().manual_seed(config.seed)
        self.setup()

    def setup(self) -> None:
        """Find the pads' link components (called at construction / scene reconfiguration)."""
        links = {link.name: link for link in self.articulation.get_links()}
        missing = [p.link_name for p in self.config.pads if p.link_name not in links]
        if missing:
            raise KeyError(
                f"sensor {self.uid!r}: articulation {self.articulation.name!r} has no link(s) "
                f"{missing!r}; links: {sorted(links)}"
            )
        self._links = [links[p.link_name] for p in self.config.pads]
        self._components = [link._objs[0] for link in self._links]
        self._pad_of: dict[int, list[int]] = {}  # id(collision shape) -> pads it carries
        self._keep = []  # the shape objects, so their ids stay valid
        for i, (pad, comp) in enumerate(zip(self.config.pads, self._components, strict=True)):
            shapes = comp.get_collision_shapes()
            if pad.shape_index is not None:
                if not 0 <= pad.shape_index < len(shapes):
                    raise IndexError(
                        f"sensor {self.uid!r}: link {pad.link_name!r} has {len(shapes)} collision "
                        f"shapes, shape_index {pad.shape_index!r} is out of range"
                    )
                shapes = [shapes[pad.shape_index]]
            for shape in shapes:
                self._keep.append(shape)
                self._pad_of.setdefault(id(shape), []).append(i)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Zero the readings and reseed the noise (``seed`` defaults to the config's)."""
        self.generator.manual_seed(self.config.seed if seed is None else int(seed))
        p = len(self.config.pads)
        self._field = torch.zeros(1, p, *self.config.grid)
        self._force = torch.zeros(1, p, 3)
        self._num_points = torch.zeros(1, p, dtype=torch.long)
        self._prev_vel: dict[int, np.ndarray] = {}
        self._weight_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.contacts = []

    # -- reading -------------------------------------------------------------------------------
    def _pressure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Contact pressure maps ``[P, H*W]`` (Pa), net forces ``[P, 3]`` (pad frame, N) and
        point counts ``[P]`` from the current contacts."""
        cfg = self.config
        p, hw = len(cfg.pads), self._taxels.shape[1]
        pressure = np.zeros((p, hw))
        net = np.zeros((p, 3))
        counts = np.zeros(p, np.int64)
        pad_of = self._pad_of
        frames = None
        inv_dt = 1.0 / self.scene.timestep
        contacts = self.scene.px.get_contacts()
        self.contacts = contacts  # the last read contacts, for the task's own metrics
        held: dict[int, tuple[object, list[tuple[int, float]]]] = {}
        rest = []  # contacts not on a pad (for the held bodies' momentum balance)
        for contact in contacts:
            s0, s1 = contact.shapes
            hit = pad_of.get(id(s0))
            side, sign = 0, inv_dt
            if hit is None:
                hit = pad_of.get(id(s1))
                side, sign = 1, -inv_dt
                if hit is None:
                    rest.append(contact)
                    continue
            pts = [
                (pt.position, pt.impulse)
                for pt in contact.points
                if pt.separation <= cfg.max_separation
            ]
            if not pts:
                continue
            imp = np.asarray([q for _, q in pts], np.float64) * sign  # [n, 3] force on the pad
            real = np.abs(imp).sum(-1) >= cfg.min_impulse * inv_dt
            if not real.any():
                continue  # speculative points only: no force
            forces = imp[real]
            force = forces.sum(0)
            if frames is None:
                frames = self._world_frames()
            for i in hit:
                f_pad = frames[i] @ force  # (n, u, v) components
                net[i] += f_pad
                press = -f_pad[0]  # > 0 when the object pushes into the pad
                if press <= 0:
                    continue
                w = self._patch_weights(i, contact.shapes[1 - side], contact.bodies[1 - side])
                if w is None or not w.any():  # not a box, or no taxel within reach: points
                    w = self._point_weights(i, frames[i], pts, real, forces)
                total = w.sum()
                if total <= 0:
                    continue
                pressure[i] += w * (press / (total * self.model.cell_area))
                counts[i] += int(real.sum())
                body = contact.bodies[1 - side]
                held.setdefault(id(body), (body, []))[1].append((i, press))
        if held and cfg.shear_from_dynamics:
            self._reconstruct_shear(rest, held, net, frames, inv_dt)
        net[:, 0] *= -1.0  # normal component > 0 when pressing
        return pressure, net, counts

    def _reconstruct_shear(self, rest, held, net, frames, inv_dt) -> None:
        """Replace the pads' tangential forces by the held bodies' momentum balance.

        PhysX contact reports carry normal impulses only (no friction), so the load a grasp
        carries tangentially (e.g. a plug jammed against a socket) is invisible in them. For
        each dynamic body on the pads: ``F_pads = m a - m g - F_other`` (``F_other``: the forces
        of its contacts in ``rest``, those not on a pad), split between the pads in proportion to
        their normal forces.
        """
        cfg = self.config
        g = np.asarray(cfg.gravity, np.float64)
        for key, (body, pads) in held.items():
            mass = getattr(body, "mass", None)
            if mass is None or getattr(body, "kinematic", False):
                continue  # static / kinematic bodies: their load is not a grasp's
            other = np.zeros(3)
            for contact in rest:
                b0, b1 = contact.bodies
                if id(b0) == key:
                    sign = inv_dt
                elif id(b1) == key:
                    sign = -inv_dt
                else:
                    continue
                for pt in contact.points:
                    if pt.separation <= cfg.max_separation:
                        other += np.asarray(pt.impulse, np.float64) * sign
            vel = np.asarray(body.linear_velocity, np.float64)
            prev = self._prev_vel.get(key, vel)
            self._prev_vel[key] = vel
            acc = (vel - prev) / cfg.control_dt
            on_body = mass * acc - mass * g - other  # what the pads exert on the body
            total = sum(press for _, press in pads)
            for i, press in pads:
                f = -on_body * (press / total)  # on pad i, world frame
                net[i, 1:] = frames[i][1:] @ f

    def _point_weights(self, i, frame, pts, real, forces) -> np.ndarray:
        """Normal force of each real point on its nearest taxel ``[H*W]`` (off-face points:
        none)."""
        w = np.zeros(self._taxels.shape[1])
        pos = np.asarray([q for q, _ in pts], np.float64)[real]  # [n, 3]
        local = (pos - self._centre_world[i]) @ frame.T  # [n, 3] (n, u, v)
        press = np.maximum(-(forces @ frame[0]), 0.0)  # [n]
        on_face = np.abs(local[:, 0]) <= self.config.pads[i].thickness_tol
        for uv, f in zip(local[on_face, 1:], press[on_face], strict=True):
            w[np.argmin(((self._uv - uv) ** 2).sum(-1))] += f
        return w

    def _world_frames(self) -> np.ndarray:
        """Pad frames ``[P, 3 (n, u, v), 3]`` in the world (caches the links' poses)."""
        self._link_poses = [comp.entity_pose for comp in self._components]
        mats = np.stack([pose.to_transformation_matrix() for pose in self._link_poses]).astype(
            np.float64
        )  # [P, 4, 4] link -> world
        self._link_mats = mats
        rot = mats[:, :3, :3]
        self._centre_world = (rot @ self._origins[:, :, None])[:, :, 0] + mats[:, :3, 3]  # [P, 3]
        return self._frames @ rot.transpose(0, 2, 1)  # [P, 3 (n, u, v), 3] world axes

    def _patch_weights(self, i: int, shape, body) -> np.ndarray | None:
        """Per-taxel contact weights ``[H*W]`` of pad ``i`` against a box (None otherwise).

        A taxel's weight grows linearly from 0 at ``patch_reach`` metres from the box surface to
        1 on it (more when penetrating), so a flat face pressed on the pad loads the whole
        overlap and an edge loads a line, as a gel pad images them.
        """
        half = getattr(shape, "half_size", None)
        if half is None:
            return None
        box_pose = body.entity_pose * shape.local_pose
        rel = (box_pose.inv() * self._link_poses[i]).to_transformation_matrix()  # link -> box
        key = (i, id(shape))
        cached = self._weight_cache.get(key)
        if cached is not None and np.abs(cached[0] - rel).max() < self.config.cache_tol:
            return cached[1]  # the pad and the box have not moved relative to each other
        pts = self._taxels[i] @ rel[:3, :3].T.astype(np.float64) + rel[:3, 3]  # [HW, 3] box
        q = np.abs(pts) - np.asarray(half, np.float64)
        sdf = np.sqrt((np.maximum(q, 0.0) ** 2).sum(-1)) + np.minimum(q.max(-1), 0.0)  # [HW]
        reach = self.config.patch_reach
        weights = np.clip((reach - sdf) * (1.0 / reach), 0.0, None)
        self._weight_cache[key] = (rel, weights)
        return weights

    def capture(self) -> None:
        """Read the current contacts into native readings (call once per control step)."""
        pressure, net, counts = self._pressure()
        if counts.any():
            grid = self.config.grid
            p_t = torch.from_numpy(pressure.astype(np.float32)).view(1, -1, *grid)  # [1, P, H, W]
            self._field = self.model(p_t, generator=self.generator)
        elif self.config.noise_std > 0:
            self._field = self.model(torch.zeros_like(self._field), generator=self.generator)
        else:
            self._field = torch.zeros_like(self._field)
        self._force = torch.from_numpy(net.astype(np.float32))[None]  # [1, P, 3]
        self._num_points = torch.from_numpy(counts)[None]  # [1, P]

    def get_obs(self, **kwargs) -> dict[str, torch.Tensor]:
        """The last captured readings: ``field [1, P, H, W]``, ``force [1, P, 3]``,
        ``num_points [1, P]``."""
        return {"field": self._field, "force": self._force, "num_points": self._num_points}

    def get_params(self) -> dict[str, torch.Tensor]:
        """Static parameters: the pads' grid cell centres ``[H*W, 2]`` and the saturation value."""
        return {
            "cell_centers": self.model.centers.clone(),
            "saturation": torch.tensor(self.model.saturation),
        }

    def get_images(self) -> torch.Tensor:
        """The fields as a grey-scale uint8 image ``[1, H, P*W, 3]`` (pads side by side)."""
        f = (self._field / self.model.saturation).clamp(0, 1)  # [1, P, H, W]
        img = (f.permute(0, 2, 1, 3).reshape(1, f.shape[2], -1) * 255).to(torch.uint8)
        return img[..., None].expand(*img.shape, 3)
