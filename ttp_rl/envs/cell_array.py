"""Piezoresistive cell arrays on a robot hand's links (the Inspire RH56DFTP's 17 arrays).

:class:`CellArraySensor` is a ManiSkill-style sensor (config dataclass, ``capture`` /
``get_obs`` / ``get_params``) over the contacts of one step (the task's
:class:`~ttp_rl.envs.sensors.TactileSensors` reads them once for all its sensors). Each loaded
contact point on a link carrying arrays is assigned to the array whose face it lies on (within
``thickness_tol`` of the plane, the nearest plane if several). PhysX reports a contact as the
few corner points of its patch, so a contact's points on one array span its patch: their normal
force is spread evenly over the cells inside the points' convex polygon (grown by half a cell's
diagonal; for one or two points, the cells that close to them), as pressure (force / cell area);
cells off the array are not sensed. Each array's
pressure map then goes through :class:`~ttp_rl.envs.gel_pad.PiezoArrayModel` (a small Gaussian
spread through the skin, read-out noise, saturation at ``max_pressure``), and is reported in the
sensor's raw counts, ``full_scale * pressure / max_pressure`` (the RH56DFTP reports 0..4095):
what :class:`~ttp_rl.spaces.tactile_robot.InspirePiezoProjector` reads.

Native readings (``get_obs``; the leading 1 is ManiSkill's env batch):

- ``field``: float ``[1, cells]``: every array flattened row-major, in the pads' order (for the
  Inspire hand 1,062 cells in :data:`~ttp_rl.spaces.tactile_robot.INSPIRE_GRIDS` order);
- ``force``: float ``[1, P, 3]``: the net contact force on each array in its frame
  ``(normal, u, v)``, normal > 0 pressing (PhysX reports normal impulses only: the tangential
  parts are those of the normal forces' directions, no friction);
- ``num_points``: long ``[1, P]``: contact points on each array.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from ttp_rl.envs.vulkan import import_sapien

import_sapien()  # before mani_skill imports sapien

from mani_skill.sensors.base_sensor import BaseSensor, BaseSensorConfig  # noqa: E402

from ttp_rl.envs.contact_forces import loaded_points  # noqa: E402
from ttp_rl.envs.gel_pad import PiezoArrayModel, pad_grid  # noqa: E402
from ttp_rl.envs.pads import TactilePadConfig, pad_shapes  # noqa: E402

__all__ = ["CellArraySensorConfig", "CellArraySensor"]


@dataclass
class CellArraySensorConfig(BaseSensorConfig):
    """Configuration of a :class:`CellArraySensor`.

    Args:
        uid: sensor name.
        pads: the arrays (each with its own ``grid``; ``grid=None`` takes ``grid`` below).
        grid: ``(rows, cols)`` of arrays without their own.
        max_pressure: a cell's saturation pressure (Pa).
        full_scale: the raw reading at saturation.
        sigma: the skin's spread (m, the Gaussian's std).
        noise_std: read-out noise as a fraction of saturation.
        max_separation: points with a larger separation (m) are speculative and ignored.
        min_impulse: points with a smaller impulse (N s, 1-norm) are ignored.
        seed: seed of the noise generator (reseeded by :meth:`CellArraySensor.reset`).
    """

    pads: tuple[TactilePadConfig, ...] = ()
    grid: tuple[int, int] = (3, 3)
    max_pressure: float = 2.0e5
    full_scale: float = 4095.0
    sigma: float = 0.5e-3
    noise_std: float = 0.0
    max_separation: float = 5.0e-4
    min_impulse: float = 1.0e-9
    seed: int = 0
    model_kwargs: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.pads:
            raise ValueError(f"sensor {self.uid!r}: needs at least one array")
        if not self.max_pressure > 0 or not self.full_scale > 0:
            raise ValueError(f"sensor {self.uid!r}: max_pressure and full_scale must be > 0, got "
                             f"{self.max_pressure!r}, {self.full_scale!r}")


class CellArraySensor(BaseSensor):
    """Pressure per cell of piezoresistive arrays on an articulation's links.

    Args:
        config: the sensor configuration.
        scene: the ManiSkill scene (CPU physics, one sub-scene).
        articulation: the ManiSkill articulation carrying the arrays.

    Per-step views for the env and the task (no copies): ``field`` / ``field_np`` (``[1,
    cells]``), ``force_rows`` ``[P, 3]``, ``normal_force`` (``P`` floats), ``force_finite``,
    ``rest_contacts`` (the step's contacts not on an array).
    """

    def __init__(self, config: CellArraySensorConfig, scene, articulation) -> None:
        super().__init__(config)
        self.scene, self.articulation = scene, articulation
        self._grids = [tuple(p.grid or config.grid) for p in config.pads]
        models: dict = {}
        self._models = []
        for pad, grid in zip(config.pads, self._grids, strict=True):
            key = (pad.size, grid)
            if key not in models:
                models[key] = PiezoArrayModel(size=pad.size, grid=grid, sigma=config.sigma,
                                              max_pressure=config.max_pressure,
                                              noise_std=config.noise_std, **config.model_kwargs)
            self._models.append(models[key])
        self._frames = [np.stack([np.asarray(p.normal, np.float64), np.asarray(p.u_axis, np.float64),
                                  np.cross(p.normal, p.u_axis)]) for p in config.pads]  # [3, 3]
        self._origins = [np.asarray(p.origin, np.float64) for p in config.pads]  # [3] each
        self._uv = []  # per array, its cell centres [H*W, 2] (u, v), row-major
        for pad, grid in zip(config.pads, self._grids, strict=True):
            uv = pad_grid(pad.size, grid).numpy()
            if pad.columns_reversed:  # column 0 at +u
                uv = uv * np.array([-1.0, 1.0])
            self._uv.append(uv)
        sizes = [g[0] * g[1] for g in self._grids]
        self._offsets = np.concatenate([[0], np.cumsum(sizes)]).tolist()  # into the flat field
        self.num_cells = int(self._offsets[-1])
        self._inv_dt = 1.0 / float(scene.timestep)
        self._min_force = config.min_impulse * self._inv_dt
        self._to_raw = config.full_scale / config.max_pressure
        self.saturation = float(config.full_scale)  # the reading's upper bound (the env's spec)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.setup()

    def setup(self) -> None:
        """Find the arrays' link components (at construction / scene reconfiguration)."""
        self._components, self._pad_of, self._keep = pad_shapes(
            self.uid, self.articulation, self.config.pads)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Zero the readings and reseed the noise (``seed`` defaults to the config's)."""
        self.generator.manual_seed(self.config.seed if seed is None else int(seed))
        p = len(self.config.pads)
        self.field_np = np.zeros((1, self.num_cells), np.float32)  # [1, cells]
        self._field = torch.from_numpy(self.field_np)
        self.force_rows = torch.zeros(p, 3)  # [P, 3]
        self.normal_force = [0.0] * p
        self.force_finite = True
        self._counts = [0] * p
        self.rest_contacts = []

    def _world(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Array ``i``'s axes ``[3 (n, u, v), 3]`` and origin ``[3]`` in the world, read once per
        capture (its link's pose is read then)."""
        got = self._world_cache.get(i)
        if got is None:
            mat = self._components[i].entity_pose.to_transformation_matrix()  # [4, 4] link->world
            rot = mat[:3, :3]
            got = self._world_cache[i] = (self._frames[i] @ rot.T, rot @ self._origins[i] + mat[:3, 3])
        return got

    def _assign(self, candidates: list[int], world_pos) -> tuple[int, float, float] | None:
        """The array a contact point (world) lies on and its ``(u, v)``, or None."""
        best = None
        pos = np.asarray(world_pos, np.float64)
        for i in candidates:
            axes, origin = self._world(i)
            n, u, v = axes @ (pos - origin)  # [3] in the array frame
            if abs(n) <= self.config.pads[i].thickness_tol and (best is None or abs(n) < best[0]):
                best = (abs(n), i, u, v)
        return None if best is None else best[1:]

    def _patch_weights(self, i: int, uv: np.ndarray) -> np.ndarray:
        """Weights ``[H*W]`` (summing to 1, or all 0) of array ``i``'s cells under a contact
        patch with corner points ``uv`` ``[r, 2]``: the cells inside their convex polygon grown
        by half a cell's diagonal (for fewer than 3 distinct points: within that distance of the
        segment or point)."""
        cells = self._uv[i]  # [HW, 2]
        (su, sv), (h, w) = self.config.pads[i].size, self._grids[i]
        tol = 0.5 * float(np.hypot(su / w, sv / h))  # half a cell's diagonal
        centre = uv.mean(0)
        order = np.argsort(np.arctan2(uv[:, 1] - centre[1], uv[:, 0] - centre[0]))
        poly = uv[order]  # counter-clockwise
        edges = np.roll(poly, -1, 0) - poly  # [r, 2]
        lengths = np.sqrt((edges**2).sum(-1))
        keep = lengths > 1e-6
        if keep.sum() >= 3:
            poly, edges, lengths = poly[keep], edges[keep], lengths[keep]
            # signed distance of each cell to each edge's line, > 0 inside
            rel = cells[:, None, :] - poly[None]  # [HW, r, 2]
            dist = (edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]) / lengths
            inside = (dist >= -tol).all(1)
        else:  # a point or a segment: distance to it
            a, b = poly[0], poly[int(np.argmax(((poly - poly[0]) ** 2).sum(-1)))]
            ab = b - a
            t = np.clip(((cells - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            near = a + t[:, None] * ab
            inside = ((cells - near) ** 2).sum(-1) <= tol * tol
        weights = inside.astype(np.float64)
        total = weights.sum()
        return weights / total if total > 0 else weights

    def capture(self, contacts=None) -> None:
        """Read one step's contacts (``scene.px.get_contacts()`` if not given) into cells."""
        if contacts is None:
            contacts = self.scene.px.get_contacts()
        p = len(self.config.pads)
        pressure = [None] * p  # per array [H*W] float64, made at its first load
        net = [[0.0, 0.0, 0.0] for _ in range(p)]
        counts = [0] * p
        rest = []
        self._world_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # this capture's poses
        pad_of, inv_dt = self._pad_of, self._inv_dt
        cfg = self.config
        for contact in contacts:
            s0, s1 = contact.shapes
            hit = pad_of.get(id(s0))
            sign = inv_dt
            if hit is None:
                hit, sign = pad_of.get(id(s1)), -inv_dt
                if hit is None:
                    rest.append(contact)
                    continue
            loaded, _ = loaded_points(contact.points, sign, cfg.max_separation, self._min_force)
            if not loaded:
                continue
            on: dict[int, list] = {}  # array -> [(u, v, normal force into it (N), f)] here
            for pt, fx, fy, fz in loaded:
                where = self._assign(hit, pt.position)
                if where is None:
                    continue  # on the link, off every array's face
                i, u, v = where
                axes = self._world(i)[0]  # [3 (n, u, v), 3] world axes
                on.setdefault(i, []).append((u, v, (axes @ np.array((fx, fy, fz))).tolist()))
            for i, pts in on.items():
                acc = net[i]
                press = 0.0
                for _, _, (fn, fu, fv) in pts:
                    acc[0], acc[1], acc[2] = acc[0] - fn, acc[1] + fu, acc[2] + fv
                    press += max(0.0, -fn)  # pushes into the array
                counts[i] += len(pts)
                if press > 0.0:
                    weights = self._patch_weights(i, np.array([(u, v) for u, v, _ in pts]))
                    if pressure[i] is None:
                        pressure[i] = np.zeros(len(weights))
                    pressure[i] += weights * (press / self._models[i].cell_area)
        field_np = np.zeros((1, self.num_cells), np.float32)
        for i in range(p):
            if pressure[i] is None and cfg.noise_std == 0:
                continue  # no load, no noise: exactly zero
            h, w = self._grids[i]
            cells = np.zeros(h * w) if pressure[i] is None else pressure[i]
            read = self._models[i].read_numpy(cells.reshape(1, 1, h, w), self.generator,
                                              nonnegative=True)  # [1, 1, H, W] Pa
            field_np[0, self._offsets[i]:self._offsets[i + 1]] = read.reshape(-1) * self._to_raw
        self.field_np, self._field = field_np, torch.from_numpy(field_np)
        rows = np.array(net, np.float32)  # [P, 3]
        self.force_rows = torch.from_numpy(rows)
        self.normal_force = rows[:, 0].tolist()
        self.force_finite = math.isfinite(float(rows.sum()))
        self._counts, self.rest_contacts = counts, rest

    @property
    def field(self) -> torch.Tensor:
        """The last captured cells ``[1, cells]`` (raw counts)."""
        return self._field

    def pad_reading(self, name: str) -> torch.Tensor:
        """One array's last reading ``[rows, cols]`` by its pad name."""
        names = [p.name for p in self.config.pads]
        if name not in names:
            raise KeyError(f"sensor {self.uid!r} has no array {name!r}; arrays: {names}")
        i = names.index(name)
        return self._field[0, self._offsets[i]:self._offsets[i + 1]].reshape(self._grids[i])

    def get_obs(self, **kwargs) -> dict[str, torch.Tensor]:
        """``field [1, cells]``, ``force [1, P, 3]``, ``num_points [1, P]``."""
        return {"field": self._field, "force": self.force_rows[None],
                "num_points": torch.tensor([self._counts], dtype=torch.long)}

    def get_params(self) -> dict[str, torch.Tensor]:
        """Static parameters: the cells per array and the saturation value."""
        return {"cells": torch.tensor([g[0] * g[1] for g in self._grids]),
                "saturation": torch.tensor(self.saturation)}

    def get_images(self) -> torch.Tensor:
        """The cells as a grey-scale uint8 strip ``[1, 1, cells, 3]``."""
        f = (self._field / self.saturation).clamp(0, 1)  # [1, cells]
        img = (f * 255).to(torch.uint8)[:, None, :, None]
        return img.expand(1, 1, self.num_cells, 3)
