"""Marks on a surface that a tool removes by pressing them within a force band.

The shared model of the paper's wiping, peeling and folding tasks, which SAPIEN's rigid bodies
cannot simulate directly: a vase's marks wiped off by a sponge (VaseWiping), a vegetable's skin
patches taken off by a peeler's blade (Peeling), the points of a paint line pressed by a pinch
(PaperFolding). Each mark is a point on the surface, in the surface body's frame; a mark is
*touched* in a control step when one of the tool's loaded contact points lies within ``radius``
of it. A touched mark is

- *pressed* when the tool's normal force on the surface lies in ``force_band`` ``(low, high)``
  and the tool slides at ``min_speed`` or faster; after ``dwell_steps`` consecutive pressed
  steps it is removed (an event);
- *violated* when the force is above ``high`` (an event: a wipe too hard, a blade digging in);
  its dwell restarts. Below ``low``, or untouched, its dwell restarts too.

Pure numpy; the task reads the tool's contacts (:func:`ttp_rl.envs.contact_events.pair_load`)
and calls :meth:`SurfaceMarks.update` once per control step.

Examples:
    >>> import numpy as np
    >>> marks = SurfaceMarks(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]), radius=0.01,
    ...                      force_band=(2.0, 10.0))
    >>> marks.update(np.array([[0.002, 0.0, 0.0]]), force=5.0, step=0).tolist()
    [0]
    >>> marks.update(np.array([[0.1, 0.0, 0.0]]), force=20.0, step=1).tolist()
    []
    >>> marks.share_removed, marks.violations
    (0.5, 1)
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SurfaceMarks", "cylinder_grid", "strip_points"]


class SurfaceMarks:
    """A set of marks and the record of what removed them.

    Args:
        points: ``[M, 3]`` the marks' positions in the surface body's frame (m).

    Keyword Args:
        radius: a contact point within this distance (m) touches a mark.
        force_band: ``(low, high)`` normal force (N) that removes a touched mark.
        dwell_steps: consecutive pressed control steps a mark needs to come off (>= 1).
        min_speed: the tool's least tangential speed (m/s) for a press to count (0: any).
        name: what a mark is called in the events (``"mark"``, ``"patch"``).

    Attributes:
        removed: ``[M]`` bool, which marks are off.
        dwell: ``[M]`` int, each mark's current run of pressed steps.
        violations: control steps in which a touched mark saw a force above the band.
        events: one dict per event: ``{"step", "kind": "removed" | "violation", "index",
            "force"}``.
    """

    def __init__(self, points, *, radius: float, force_band: tuple[float, float],
                 dwell_steps: int = 1, min_speed: float = 0.0, name: str = "mark") -> None:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"SurfaceMarks: points must be [M, 3] with M >= 1, got shape "
                             f"{pts.shape}")
        low, high = (float(f) for f in force_band)
        if not 0.0 <= low < high:
            raise ValueError(f"SurfaceMarks: force_band must be (low, high) with 0 <= low < high, "
                             f"got {force_band!r}")
        if radius <= 0 or int(dwell_steps) < 1 or min_speed < 0:
            raise ValueError(f"SurfaceMarks: need radius > 0, dwell_steps >= 1, min_speed >= 0; "
                             f"got {radius!r}, {dwell_steps!r}, {min_speed!r}")
        self.points = pts
        self.radius, self.low, self.high = float(radius), low, high
        self.dwell_steps, self.min_speed = int(dwell_steps), float(min_speed)
        self.name = name
        self.reset()

    def __len__(self) -> int:
        return len(self.points)

    def reset(self) -> None:
        """Every mark back on, no events."""
        self.removed = np.zeros(len(self.points), dtype=bool)
        self.dwell = np.zeros(len(self.points), dtype=np.int64)
        self.violations = 0
        self.events: list[dict] = []

    @property
    def share_removed(self) -> float:
        return float(self.removed.mean())

    @property
    def all_removed(self) -> bool:
        return bool(self.removed.all())

    def touched(self, contact_points) -> np.ndarray:
        """``[M]`` bool: the marks still on within ``radius`` of a point of ``contact_points``
        ``[N, 3]`` (surface frame)."""
        pts = np.asarray(contact_points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros(len(self.points), dtype=bool)
        d2 = ((self.points[:, None, :] - pts[None, :, :]) ** 2).sum(-1)  # [M, N]
        return (d2.min(1) <= self.radius ** 2) & ~self.removed

    def update(self, contact_points, *, force: float, speed: float = math.inf,
               step: int = 0) -> np.ndarray:
        """Fold in one control step.

        Args:
            contact_points: ``[N, 3]`` the tool's loaded contact points on the surface (surface
                frame; ``[0, 3]``: no contact).

        Keyword Args:
            force: the tool's total normal force on the surface this step (N). NaN raises.
            speed: the tool's tangential speed over the surface (m/s).
            step: the control step (for the events).

        Returns:
            the indices of the marks removed in this step.
        """
        if force != force:
            raise ValueError(f"SurfaceMarks.update: the {self.name}s' contact force is NaN at "
                             f"step {step}")
        touched = self.touched(contact_points)
        pressed = touched & (self.low <= force <= self.high) & (speed >= self.min_speed)
        if force > self.high and touched.any():
            self.violations += 1
            for i in np.flatnonzero(touched).tolist():
                self.events.append({"step": int(step), "kind": "violation", "index": i,
                                    "force": float(force)})
        self.dwell = np.where(pressed, self.dwell + 1, 0)
        done = np.flatnonzero(pressed & (self.dwell >= self.dwell_steps))
        self.removed[done] = True
        for i in done.tolist():
            self.events.append({"step": int(step), "kind": "removed", "index": i,
                                "force": float(force)})
        return done


def cylinder_grid(radius: float, length: float, n_theta: int, n_z: int, *,
                  theta_range: tuple[float, float] = (0.0, 2 * math.pi)) -> np.ndarray:
    """``[n_theta * n_z, 3]`` points on a cylinder's side (axis = the frame's z, centred at the
    origin): patch centres of a (theta, z) grid, theta-major."""
    t0, t1 = theta_range
    full = math.isclose(t1 - t0, 2 * math.pi)
    thetas = np.linspace(t0, t1, n_theta, endpoint=not full) + (
        (t1 - t0) / n_theta / 2 if full else 0.0)
    zs = (np.arange(n_z) + 0.5) / n_z * length - length / 2
    th, z = np.meshgrid(thetas, zs, indexing="ij")
    return np.stack([radius * np.cos(th), radius * np.sin(th), z], -1).reshape(-1, 3)


def strip_points(start, end, n: int) -> np.ndarray:
    """``[n, 3]`` points evenly spaced on the segment from ``start`` to ``end`` (a paint line, a
    row of marks), ends included."""
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
