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
        self._taxels_t = np.ascontiguousarray(self._taxels.transpose(0, 2, 1))  # [P, 3, HW]
        self._gravity = np.asarray(config.gravity, np.float64)  # [3]
        self._inv_dt = 1.0 / float(scene.timestep)  # impulse (N s) -> force (N) per sim step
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
        self._shapes: dict[int, tuple] = {}  # id(shape) -> (shape, half size, local pose)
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
        self._prev_vel: dict[int, tuple[object, np.ndarray]] = {}  # id(body) -> (body, vel)
        self._weight_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.contacts = []

    # -- reading -------------------------------------------------------------------------------
    def _shape_info(self, shape) -> tuple[object, np.ndarray | None, object]:
        """``(shape, half size [3] or None, local pose)`` of a collision shape, cached by id.

        SAPIEN hands out a new Python wrapper (and id) for a shape each time it reports a contact
        unless one is alive: the cache keeps it alive, so the ids (and the patch-weight cache
        keyed by them) stay valid from one step to the next.
        """
        info = self._shapes.get(id(shape))
        if info is None:
            half = getattr(shape, "half_size", None)
            half = None if half is None else np.asarray(half, np.float64)
            info = self._shapes[id(shape)] = (shape, half, shape.local_pose)
        return info

    def _pressure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Contact pressure maps ``[P, H*W]`` (Pa), net forces ``[P, 3]`` (pad frame, N) and
        point counts ``[P]`` from the current contacts.

        One pass over the contacts sorts them into those on a pad (``touching``) and the rest;
        the points of all touching contacts are then filtered and summed as arrays.
        """
        cfg = self.config
        p, hw = self._taxels.shape[:2]
        pressure = np.zeros((p, hw))
        net = np.zeros((p, 3))
        counts = np.zeros(p, np.int64)
        contacts = self.scene.px.get_contacts()
        self.contacts = contacts  # the last read contacts, for the task's own metrics
        pad_of = self._pad_of
        touching, rest = [], []  # (contact, pads, side, points); contacts not on a pad
        for contact in contacts:
            s0, s1 = contact.shapes
            hit, side = pad_of.get(id(s0)), 0
            if hit is None:
                hit, side = pad_of.get(id(s1)), 1
                if hit is None:
                    rest.append(contact)
                    continue
            points = contact.points
            if points:
                touching.append((contact, hit, side, points))
        if not touching:
            return pressure, net, counts
        inv_dt = self._inv_dt
        starts, n = [], 0  # [C] first point of each contact
        for t in touching:
            starts.append(n)
            n += len(t[3])
        sep = np.fromiter((pt.separation for t in touching for pt in t[3]), np.float64, n)  # [N]
        imp = np.asarray([pt.impulse for t in touching for pt in t[3]], np.float64)  # [N, 3]
        for t, a in zip(touching, starts, strict=True):
            if t[2]:  # the pad is the contact's second body: its impulse points the other way
                imp[a : a + len(t[3])] *= -1.0
        imp *= inv_dt  # [N, 3] force on the pad (N)
        on = sep <= cfg.max_separation  # [N] not speculative
        mag = np.abs(imp)  # [N, 3]
        real = on & (mag[:, 0] + mag[:, 1] + mag[:, 2] >= cfg.min_impulse * inv_dt)  # [N] loaded
        if not real.any():
            return pressure, net, counts  # speculative points only: no force
        force = np.add.reduceat(imp * real[:, None], starts)  # [C, 3] per contact
        n_real = np.add.reduceat(real.astype(np.int64), starts)  # [C]
        frames = self._world_frames()  # [P, 3, 3]
        pair_c = [c for c, t in enumerate(touching) for _ in t[1]]  # [K] contact of each pair
        pair_i = [i for t in touching for i in t[1]]  # [K] pad of each pair
        f_pad = (frames[pair_i] @ force[pair_c][:, :, None])[:, :, 0]  # [K, 3] (n, u, v)
        np.add.at(net, pair_i, f_pad)  # in contact order
        press = -f_pad[:, 0]  # [K] > 0 when the object pushes into the pad
        active = [k for k in range(len(pair_i)) if n_real[pair_c[k]] and press[k] > 0]
        if active:
            held: dict[int, tuple[object, list[tuple[int, float]]]] = {}
            others = [(touching[pair_c[k]], pair_i[k]) for k in active]
            weights = self._patch_weights(
                [i for _, i in others],
                [t[0].shapes[1 - t[2]] for t, _ in others],
                [t[0].bodies[1 - t[2]] for t, _ in others],
            )
            scale = self.model.cell_area
            for (t, i), k, w in zip(others, active, weights, strict=True):
                if w is None or not w.any():  # not a box, or no taxel within reach: points
                    a, b = starts[pair_c[k]], starts[pair_c[k]] + len(t[3])
                    w = self._point_weights(i, frames[i], t[3], real[a:b], imp[a:b])
                total = w.sum()
                if total <= 0:
                    continue
                pressure[i] += w * (press[k] / (total * scale))
                counts[i] += int(n_real[pair_c[k]])
                body = t[0].bodies[1 - t[2]]
                held.setdefault(id(body), (body, []))[1].append((i, float(press[k])))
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
        g = self._gravity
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
            prev = self._prev_vel.get(key, (body, vel))[1]
            self._prev_vel[key] = (body, vel)  # the body is kept alive: its id stays its own
            acc = (vel - prev) / cfg.control_dt
            on_body = mass * acc - mass * g - other  # what the pads exert on the body
            total = sum(press for _, press in pads)
            for i, press in pads:
                f = -on_body * (press / total)  # on pad i, world frame
                net[i, 1:] = frames[i][1:] @ f

    def _point_weights(self, i, frame, points, real, forces) -> np.ndarray:
        """Normal force of each real point of one contact on its nearest taxel ``[H*W]``
        (off-face points: none). ``points``: the contact's ``n`` points; ``real [n]``: those
        that carry force; ``forces [n, 3]``: their forces on the pad (N, world)."""
        w = np.zeros(self._taxels.shape[1])
        pos = np.asarray([pt.position for pt in points], np.float64)[real]  # [r, 3]
        local = (pos - self._centre_world[i]) @ frame.T  # [r, 3] (n, u, v)
        press = np.maximum(-(forces[real] @ frame[0]), 0.0)  # [r]
        on_face = np.abs(local[:, 0]) <= self.config.pads[i].thickness_tol
        for uv, f in zip(local[on_face, 1:], press[on_face], strict=True):
            w[np.argmin(((self._uv - uv) ** 2).sum(-1))] += f
        return w

    def _world_frames(self) -> np.ndarray:
        """Pad frames ``[P, 3 (n, u, v), 3]`` in the world (caches the links' poses)."""
        self._link_poses = [comp.entity_pose for comp in self._components]
        mats = np.array(
            [pose.to_transformation_matrix() for pose in self._link_poses], np.float64
        )  # [P, 4, 4] link -> world
        rot = mats[:, :3, :3]
        self._centre_world = (rot @ self._origins[:, :, None])[:, :, 0] + mats[:, :3, 3]  # [P, 3]
        return self._frames @ rot.transpose(0, 2, 1)  # [P, 3 (n, u, v), 3] world axes

    def _patch_weights(self, pads: list[int], shapes: list, bodies: list) -> list:
        """Per-taxel contact weights ``[H*W]`` of pad ``pads[k]`` against box ``shapes[k]`` of
        ``bodies[k]``, for each ``k`` (None where the shape is not a box).

        A taxel's weight grows linearly from 0 at ``patch_reach`` metres from the box surface to
        1 on it (more when penetrating), so a flat face pressed on the pad loads the whole
        overlap and an edge loads a line, as a gel pad images them. Weights are reused while the
        pad and the box move less than ``cache_tol`` relative to each other; the others are
        computed for all pairs at once.
        """
        out: list = [None] * len(pads)
        todo = []  # (k, key, rel [4, 4], half [3])
        tol = self.config.cache_tol
        for k, (i, shape, body) in enumerate(zip(pads, shapes, bodies, strict=True)):
            shape, half, local = self._shape_info(shape)
            if half is None:
                continue
            box_pose = body.entity_pose * local
            rel = (box_pose.inv() * self._link_poses[i]).to_transformation_matrix()  # link->box
            key = (i, id(shape))
            cached = self._weight_cache.get(key)
            if cached is not None and np.abs(cached[0] - rel).max() < tol:
                out[k] = cached[1]  # the pad and the box have not moved relative to each other
            else:
                todo.append((k, key, rel, half))
        if todo:
            # component-major [K, 3, HW] arrays: numpy reduces a size-3 last axis slowly
            rel = np.array([t[2] for t in todo], np.float64)  # [K, 4, 4] link -> box
            half = np.array([t[3] for t in todo])  # [K, 3]
            q = rel[:, :3, :3] @ self._taxels_t[[t[1][0] for t in todo]]  # [K, 3, HW] box axes
            q += rel[:, :3, 3:]  # [K, 3, HW] taxels in the box frame
            np.abs(q, out=q)
            q -= half[:, :, None]  # [K, 3, HW] per-axis excess over the half size
            x, y, z = q[:, 0], q[:, 1], q[:, 2]  # [K, HW] each
            inside = np.minimum(np.maximum(np.maximum(x, y), z), 0.0)  # [K, HW]
            np.maximum(q, 0.0, out=q)
            q *= q
            sdf = np.sqrt(x + y + z) + inside  # [K, HW] signed distance to the box
            reach = self.config.patch_reach
            weights = np.maximum((reach - sdf) * (1.0 / reach), 0.0)  # [K, HW]
            for (k, key, r, _), w in zip(todo, weights, strict=True):
                self._weight_cache[key] = (r, w)
                out[k] = w
        return out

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
