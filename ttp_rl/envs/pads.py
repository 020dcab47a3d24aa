"""Pad geometry of :class:`~ttp_rl.envs.tactile_sensor.ContactTactileSensor`.

:class:`TactilePadConfig` places one sensing surface on an articulation link (its centre,
normal, in-plane axis, size, and the collision shape it belongs to); :func:`panda_gel_pads` gives
the Franka (panda) gripper's two finger pads. Plain dataclasses: importing this module does not
import sapien / mani_skill.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["TactilePadConfig", "panda_gel_pads", "pad_shapes"]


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
        grid: ``(rows, cols)`` cells of this pad (``None``: the sensor's ``grid``). Rows run
            along ``v``, columns along ``u`` (:func:`~ttp_rl.envs.gel_pad.pad_grid`).
        name: the pad's name (e.g. an Inspire array's, ``"index_tip"``; ``None``: unnamed).
        columns_reversed: column 0 at ``+u`` (the columns run along ``-u``): a grid whose
            columns must run the other way than ``v = normal x u`` allows, e.g. to read the
            projector's radial-to-ulnar order on a hand whose frames give ulnar-to-radial.
    """

    link_name: str
    origin: tuple[float, float, float]
    normal: tuple[float, float, float]
    u_axis: tuple[float, float, float]
    size: tuple[float, float]
    thickness_tol: float = 2.0e-3
    shape_index: int | None = None
    grid: tuple[int, int] | None = None
    name: str | None = None
    columns_reversed: bool = False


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


def pad_shapes(uid: str, articulation, pads) -> tuple[list, dict[int, list[int]], list]:
    """Where a sensor's pads sit on a ManiSkill articulation (at setup / reconfiguration).

    Returns ``(components, pad_of, keep)``: each pad's link component, ``id(collision shape)``
    -> the pads on that shape (all of a link's shapes, or its ``shape_index``-th), and the shape
    objects themselves (kept alive so that their ids stay theirs). A pad on a missing link
    raises ``KeyError`` listing the articulation's links; a ``shape_index`` out of range raises
    ``IndexError``.
    """
    links = {link.name: link for link in articulation.get_links()}
    missing = sorted({p.link_name for p in pads if p.link_name not in links})
    if missing:
        raise KeyError(f"sensor {uid!r}: articulation {articulation.name!r} has no link(s) "
                       f"{missing}; its links: {sorted(links)}")
    components = [links[p.link_name]._objs[0] for p in pads]
    pad_of: dict[int, list[int]] = {}
    keep = []
    for i, (pad, comp) in enumerate(zip(pads, components, strict=True)):
        shapes = comp.get_collision_shapes()
        if pad.shape_index is not None:
            if not 0 <= pad.shape_index < len(shapes):
                raise IndexError(f"sensor {uid!r}: link {pad.link_name!r} has {len(shapes)} "
                                 f"collision shapes, shape_index {pad.shape_index!r} is out of "
                                 "range")
            shapes = [shapes[pad.shape_index]]
        for shape in shapes:
            keep.append(shape)
            pad_of.setdefault(id(shape), []).append(i)
    return components, pad_of, keep
