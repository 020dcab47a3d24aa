"""Contact forces on a task's bodies, for its threshold events (a break, a wipe, a peel).

A task reads one control step's PhysX contacts (:meth:`ttp_rl.envs.tasks.base.TactileTask.
step_contacts`) and asks what force one body carries (:func:`body_load`), or what one body
exerts on another and where (:func:`pair_load`). PhysX reports contact impulses per point over
the last simulation substep; a force is the impulse over that substep's duration (``inv_dt`` =
the simulation frequency). It reports normal impulses only, so a point's force is its normal
force. :class:`ForceFilter` smooths a force over control steps (the "filtered" force a break
test compares with its threshold, so a single-substep spike of the solver does not count).

Bodies are PhysX components (``actor._objs[0].find_component_by_type(...)`` or a link's
``_objs[0]``); they are compared by identity. Plain Python floats and small numpy arrays: a
step has a few contacts with a few points each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ContactLoad", "ForceFilter", "body_load", "pair_load", "tangential_speed"]

#: points further apart than this (m) are speculative: they carry no force yet
MAX_SEPARATION = 1e-3


@dataclass
class ContactLoad:
    """The load one body carries from its contacts in one step.

    Attributes:
        points: ``[N, 3]`` world positions of the loaded contact points (m).
        normals: ``[N, 3]`` their unit normals, pointing into the body (world).
        forces: ``[N]`` their normal forces (N, >= 0).
        others: the other body of each point.
    """

    points: np.ndarray
    normals: np.ndarray
    forces: np.ndarray
    others: list

    @property
    def total(self) -> float:
        """The sum of the points' normal forces (N): what squeezes the body, even when two
        opposite pushes cancel in the net force."""
        return float(self.forces.sum())

    @property
    def net(self) -> np.ndarray:
        """``[3]`` the net contact force on the body (N, world)."""
        return (self.normals * self.forces[:, None]).sum(0)

    def __len__(self) -> int:
        return len(self.forces)


def _empty() -> ContactLoad:
    return ContactLoad(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), [])


def body_load(contacts, body, *, inv_dt: float, exclude=(), only=None,
              max_sep: float = MAX_SEPARATION) -> ContactLoad:
    """The loaded contact points on ``body``.

    Args:
        contacts: one step's PhysX contacts.
        body: the PhysX component whose load is wanted.

    Keyword Args:
        inv_dt: 1 / the simulation substep (Hz): impulse -> force.
        exclude: other bodies whose contacts do not count (e.g. the table a chip rests on).
        only: if given, only contacts with these bodies count.
        max_sep: points separated by more (m) are speculative and dropped.

    A point with a NaN impulse is kept (its force NaN): a fault is never dropped.
    """
    excluded = {id(b) for b in exclude}
    allowed = None if only is None else {id(b) for b in only}
    pts, nrm, frc, oth = [], [], [], []
    key = id(body)
    for contact in contacts:
        b0, b1 = contact.bodies
        if id(b0) == key:  # PhysX's normal points from the second body into the first
            other, sign = b1, 1.0
        elif id(b1) == key:
            other, sign = b0, -1.0
        else:
            continue
        if id(other) in excluded or (allowed is not None and id(other) not in allowed):
            continue
        for pt in contact.points:
            if pt.separation > max_sep:  # (NaN compares False: kept)
                continue
            imp = pt.impulse.tolist()
            force = (imp[0] ** 2 + imp[1] ** 2 + imp[2] ** 2) ** 0.5 * inv_dt
            if force == 0.0:
                continue
            pts.append(pt.position.tolist())
            nrm.append([sign * n for n in pt.normal.tolist()])
            frc.append(force)
            oth.append(other)
    if not frc:
        return _empty()
    return ContactLoad(np.asarray(pts), np.asarray(nrm), np.asarray(frc), oth)


def pair_load(contacts, body, other, *, inv_dt: float,
              max_sep: float = MAX_SEPARATION) -> ContactLoad:
    """The loaded points between ``body`` and ``other`` (normals into ``body``)."""
    return body_load(contacts, body, inv_dt=inv_dt, only=(other,), max_sep=max_sep)


def tangential_speed(velocity, normal) -> float:
    """The speed (m/s) of a relative ``velocity`` ``[3]`` along the plane normal to ``normal``
    ``[3]`` (unit): how fast a tool slides over a surface."""
    v = np.asarray(velocity, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    return float(np.linalg.norm(v - (v @ n) * n))


class ForceFilter:
    """An exponential moving average of a force over control steps.

    Args:
        alpha: the weight of the newest value (1: no smoothing).
    """

    def __init__(self, alpha: float = 0.5) -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"ForceFilter: alpha must be in (0, 1], got {alpha!r}")
        self.alpha = float(alpha)
        self.value = 0.0
        self.peak = 0.0

    def reset(self) -> None:
        self.value = 0.0
        self.peak = 0.0

    def update(self, force: float) -> float:
        """Fold in this step's ``force`` (N); returns the filtered value (NaN propagates)."""
        self.value = self.alpha * float(force) + (1.0 - self.alpha) * self.value
        if not self.value <= self.peak:  # a larger value, or NaN
            self.peak = self.value
        return self.value
