"""Contact force helpers of :class:`~ttp_rl.envs.tactile_sensor.ContactTactileSensor`.

Reading SAPIEN contacts into pad loads: the loaded (non-speculative) points of one contact and
their force (:func:`loaded_points`), a world vector in a pad's frame (:func:`world_to_pad`),
how a contact's load spreads over a pad's taxels (:class:`BoxPatchWeights` against a box, cached
while the pad and the box hold still; :func:`nearest_taxel_weights` for the points of any other
shape) and the load the pads carry on a held body from its momentum balance
(:func:`pads_load_on_body`), since PhysX reports no friction impulses. The per-point code uses
plain Python floats: a contact has a few points, for which numpy's per-call cost would dominate.
"""

from __future__ import annotations

import numpy as np

from ttp_rl.envs.gel_pad import box_reach_weights

__all__ = [
    "BoxPatchWeights",
    "close",
    "loaded_points",
    "nearest_taxel_weights",
    "pads_load_on_body",
    "world_to_pad",
]


def close(a: list[float], b: list[float], tol: float) -> bool:
    """Whether the vectors ``a`` and ``b`` differ by less than ``tol`` in every component."""
    return all(abs(x - y) < tol for x, y in zip(a, b, strict=True))


def loaded_points(
    points, sign: float, max_sep: float, min_force: float
) -> tuple[list, tuple[float, float, float]]:
    """The points of one contact that carry force and their total.

    Args:
        points: the contact's points.
        sign: ``+-1 / dt``, negative when the pad is the contact's second body.
        max_sep: points with a larger separation (m) are speculative and dropped.
        min_force: points with a smaller force (N, 1-norm) are dropped.

    Returns:
        ``(loaded, force)``: ``(point, fx, fy, fz)`` per loaded point, with its force on the
        pad (N, world), and their sum. A point with a NaN separation or impulse is kept (the
        sum is then NaN and the sensor's ``force_finite`` False): a fault is never dropped.
    """
    loaded = []
    fx = fy = fz = 0.0
    for pt in points:
        if not pt.separation > max_sep:  # (NaN: kept)
            x, y, z = pt.impulse.tolist()
            x, y, z = x * sign, y * sign, z * sign
            size = abs(x) + abs(y) + abs(z)
            if size >= min_force or size != size:  # loaded, or NaN
                loaded.append((pt, x, y, z))
                fx, fy, fz = fx + x, fy + y, fz + z
    return loaded, (fx, fy, fz)


def world_to_pad(q, axes, f: tuple[float, float, float]) -> tuple[float, float, float]:
    """A world vector ``f`` in a pad's frame ``(n, u, v)``: rotated into the link frame by the
    inverse of the link pose's quaternion ``q`` (``(w, x, y, z)``, link -> world), then onto the
    pad's ``axes`` (three 3-tuples in the link frame). Python floats."""
    w, x, y, z = q
    fx, fy, fz = f
    # R^T f = f + w t - r x t with t = -2 r x f (r = (x, y, z))
    tx, ty, tz = -2.0 * (y * fz - z * fy), -2.0 * (z * fx - x * fz), -2.0 * (x * fy - y * fx)
    lx = fx + w * tx - (y * tz - z * ty)
    ly = fy + w * ty - (z * tx - x * tz)
    lz = fz + w * tz - (x * ty - y * tx)
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = axes
    return ax * lx + ay * ly + az * lz, bx * lx + by * ly + bz * lz, cx * lx + cy * ly + cz * lz


def nearest_taxel_weights(
    mat: np.ndarray,
    frame: np.ndarray,
    origin: np.ndarray,
    uv: np.ndarray,
    loaded: list,
    thickness_tol: float,
) -> np.ndarray:
    """Normal force of each loaded point of one contact on its nearest taxel ``[H*W]``.

    Args:
        mat: the pad link's pose ``[4, 4]`` (link -> world).
        frame: the pad's axes ``[3 (n, u, v), 3]`` in the link frame.
        origin: the pad centre ``[3]`` in the link frame.
        uv: the taxel centres ``[H*W, 2]`` on the pad.
        loaded: the contact's :func:`loaded_points`.
        thickness_tol: points farther than this from the pad's plane (m) are off its face and
            load no taxel.
    """
    w = np.zeros(uv.shape[0])
    frame = frame @ mat[:3, :3].T  # [3 (n, u, v), 3] world axes
    centre = mat[:3, :3] @ origin + mat[:3, 3]  # [3] pad centre (world)
    pos = np.asarray([pt[0].position for pt in loaded], np.float64)  # [r, 3]
    forces = np.asarray([pt[1:] for pt in loaded], np.float64)  # [r, 3] (N, world)
    local = (pos - centre) @ frame.T  # [r, 3] (n, u, v)
    press = np.maximum(-(forces @ frame[0]), 0.0)  # [r]
    on_face = np.abs(local[:, 0]) <= thickness_tol
    for p, f in zip(local[on_face, 1:], press[on_face], strict=True):
        w[np.argmin(((uv - p) ** 2).sum(-1))] += f
    return w


def pads_load_on_body(
    body,
    key: int,
    rest: list,
    prev_vel: dict,
    max_sep: float,
    inv_dt: float,
    dt: float,
    gravity: tuple[float, float, float],
) -> tuple[float, float, float] | None:
    """The force (N, world) the pads exert on a held ``body``: ``m a - m g - F_other``.

    ``F_other``: the forces of the body's contacts in ``rest`` (those not on a pad); ``a``: from
    its linear velocity now and at the previous call (``prev_vel``: ``key`` (its id) -> ``(body,
    velocity)``, updated; the body is kept alive so its id stays its own), ``dt`` apart. ``None``
    for a static or kinematic body: its load is not a grasp's.
    """
    mass = getattr(body, "mass", None)
    if mass is None or getattr(body, "kinematic", False):
        return None
    gx, gy, gz = gravity
    ox = oy = oz = 0.0  # F_other (N, world)
    for contact in rest:
        b0, b1 = contact.bodies
        if id(b0) == key:
            sign = inv_dt
        elif id(b1) == key:
            sign = -inv_dt
        else:
            continue
        for pt in contact.points:
            if pt.separation <= max_sep:
                x, y, z = pt.impulse.tolist()
                ox, oy, oz = ox + x * sign, oy + y * sign, oz + z * sign
    vx, vy, vz = vel = tuple(body.linear_velocity.tolist())
    px, py, pz = prev_vel.get(key, (body, vel))[1]
    prev_vel[key] = (body, vel)
    return (
        mass * ((vx - px) / dt) - mass * gx - ox,
        mass * ((vy - py) / dt) - mass * gy - oy,
        mass * ((vz - pz) / dt) - mass * gz - oz,
    )


class BoxPatchWeights:
    """Per-taxel contact weights of the pads against boxes, cached while their relative pose
    holds (:func:`~ttp_rl.envs.gel_pad.box_reach_weights` computes them).

    Args:
        taxels: the pads' taxel centres ``[P, H*W, 3]`` in their link frames.
        reach: taxels within this distance (m) of a touching box share its load.
        tol: a pad's weights against a box are reused while their relative pose moves less
            than this (m, and rad in the rotation matrix's entries).
    """

    def __init__(self, taxels: np.ndarray, reach: float, tol: float) -> None:
        p, hw = taxels.shape[:2]
        self.taxels_h = np.concatenate(
            [taxels.transpose(0, 2, 1), np.ones((p, 1, hw))], 1
        )  # [P, 4, HW] homogeneous taxel centres, component-major
        self._taxels_r = self.taxels_h / reach  # in units of reach (:func:`box_reach_weights`)
        self.all_pads = list(range(p))
        self.reach, self.tol = reach, tol
        self.forget_shapes()
        self.clear()

    def forget_shapes(self) -> None:
        """Drop the shapes seen so far (at a scene reconfiguration)."""
        # id(shape) -> (shape, half size [3, 1] in units of reach, local pose)
        self.shapes: dict[int, tuple] = {}

    def clear(self) -> None:
        """Drop the cached weights (at a reset)."""
        # (pad, id(box shape)) -> (link->box [4, 4], weights [H*W])
        self.cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.shift: dict[tuple[int, int], list[float]] = {}  # their translations

    def shape_info(self, shape) -> tuple[object, np.ndarray | None, object]:
        """``(shape, half size / reach [3, 1] or None, local pose)`` of a shape, cached by id.

        SAPIEN hands out a new Python wrapper (and id) for a shape each time it reports a contact
        unless one is alive: the cache keeps it alive, so the ids (and the weight cache keyed by
        them) stay valid from one step to the next.
        """
        info = self.shapes.get(id(shape))
        if info is None:
            half = getattr(shape, "half_size", None)
            if half is not None:  # [3, 1] in units of reach
                half = np.asarray(half, np.float64).reshape(3, 1) / self.reach
            info = self.shapes[id(shape)] = (shape, half, shape.local_pose)
        return info

    def __call__(self, pads: list[int], others: list[tuple], link_poses: list) -> list:
        """Weights ``[H*W]`` of pad ``pads[k]`` (link pose ``link_poses[pads[k]]``) against
        ``others[k] = (shape, body)``, a box, and their sum: ``(weights, total)`` for each ``k``
        (None where the shape is not a box). Weights are reused while the pad and the box move
        less than ``tol`` relative to each other; the others are computed for all pairs at
        once."""
        out: list = [None] * len(pads)
        todo = []  # (k, key, rel [4, 4], half [3, 1])
        tol, cache, shifts, shapes = self.tol, self.cache, self.shift, self.shapes
        box = None  # (id(shape), world -> box pose) of the last box (the pads share a held one)
        for k, (i, (shape, body)) in enumerate(zip(pads, others, strict=True)):
            sid = id(shape)
            info = shapes.get(sid)
            shape, half, local = self.shape_info(shape) if info is None else info
            if half is None:
                continue
            if box is None or box[0] != sid:
                box = (sid, (body.entity_pose * local).inv())
            rel_pose = box[1] * link_poses[i]  # link -> box
            rel = rel_pose.to_transformation_matrix()  # [4, 4]
            key, shift = (i, sid), rel_pose.p.tolist()
            cached = cache.get(key)
            if cached is not None:
                # the pad and the box have not moved relative to each other: the translation (a
                # cheap first test) and the whole matrix within tol
                (x, y, z), (px, py, pz) = shift, shifts[key]
                if (
                    abs(x - px) < tol
                    and abs(y - py) < tol
                    and abs(z - pz) < tol
                    and np.maximum.reduce(np.abs(cached[0] - rel), None) < tol
                ):
                    out[k] = (cached[1], float(cached[1].sum()))
                    continue
            todo.append((k, key, rel, half))
            shifts[key] = shift
        if todo:
            pads_k = [t[1][0] for t in todo]
            taxels = self._taxels_r if pads_k == self.all_pads else self._taxels_r.take(pads_k, 0)
            weights, totals = box_reach_weights(
                np.array([t[2][:3] for t in todo], np.float64),  # [K, 3, 4] link -> box
                np.array([t[3] for t in todo]),  # [K, 3, 1]
                taxels,
            )
            for (k, key, r, _), w, total in zip(todo, weights, totals, strict=True):
                cache[key] = (r, w)
                out[k] = (w, total)
        return out
