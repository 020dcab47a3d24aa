"""The Inspire RH56DFTP's 17 piezoresistive arrays on the links of ManiSkill's Inspire RH56DFX.

:func:`inspire_cell_arrays` gives one :class:`~ttp_rl.envs.pads.TactilePadConfig` per array, in
the order, with the names and ``(rows, cols)`` of
:data:`ttp_rl.spaces.tactile_robot.INSPIRE_GRIDS`. Plain data: importing this module imports
neither sapien nor mani_skill.

Geometry, measured on the links' PhysX collision hulls (one convex mesh per link, so
``shape_index`` is ``None``) of ManiSkill 3.0.1's ``inspire_hand_{right,left}.urdf``, in each
link's frame: a finger link's x runs proximal -> distal, z is its joint axis and -y its volar
(palm) side, the side its joints flex toward; the hand base's +z (right hand; -z on the left)
is the palm's normal and +y points from the wrist to the fingers. Each origin is the point
where a ray along ``-normal`` enters the hull at the array's centre; each normal is the face's
outward normal (averaged over its hull facets); the sizes keep every cell on the face. Finger
and thumb links use the same meshes in both hands, so their rows are the same for ``"left"``;
the left palm is the mirror image (z -> -z) of the right one, whose ``u`` then flips.

Cell layout (:func:`~ttp_rl.envs.gel_pad.pad_grid`): rows along ``v = normal x u``, row 0 at
the proximal end (the wrist end of the palm), columns along ``u``, column 0 at ``-u``. ``u`` is
the link's -z on every finger and thumb array, which makes ``v`` distal; on the tips (whose
normal points distally) row 0 is the volar side and the rows run over the end cap toward the
nail. Columns therefore run, on the **right** hand, **ulnar -> radial** on the fingers and the
palm (column 0 on the little-finger side; the reverse of ``tactile_robot``'s "column 0 on the
radial / thumb side", so those arrays set ``columns_reversed``: the sensor then reads column 0 on
the radial side) and, on the thumb (opposed, its pad facing the
fingers), from its outer (radial) border toward the index finger. On the left hand all of it
is mirrored: radial -> ulnar on the fingers and the palm.

======== ============================ ========== ======= ==========================================
array    link (``{side}_hand_...``)   size (mm)  tol mm  where
======== ============================ ========== ======= ==========================================
tip      ``{finger}_middle``          4 x 4      2.5     distal end cap of the last link (curved)
nail     ``{finger}_middle``          7 x 20     2.0     volar face of the last link (little: 18,
                                                         middle: 22 mm long)
pad      ``{finger}_proximal``        9 x 20     2.0     volar face of the proximal link
th. tip  ``thumb_distal``             5 x 5      2.5     distal end cap of the thumb
th. nail ``thumb_distal``             7 x 16     2.0     volar face of the thumb's last link
th. mid. ``thumb_proximal``           8 x 8      2.0     volar face, between the MCP and IP joints
th. pad  ``thumb_metacarpal``         7 x 24     2.5     volar strip of the metacarpal (the thumb's
                                                         largest segment; the hull is beveled
                                                         there, hence 2.5 mm)
palm     ``hand_base_link``           44 x 40    2.0     flat palm face 4.2-8.2 cm from the wrist
                                                         (finger roots: 10.5), x -3.1..1.3 cm
======== ============================ ========== ======= ==========================================

Sizes are ``(u, v)`` = (across, along). ``{finger}`` is ``index``, ``middle``, ``ring``,
``pinky``; the ``little_*`` arrays sit on the ``pinky`` links. The tip caps are rounded: their
cells lie up to 2.3 mm below the tangent plane (middle finger), hence ``thickness_tol`` 2.5 mm.
"""

from __future__ import annotations

import math

from ttp_rl.envs.pads import TactilePadConfig

__all__ = ["inspire_cell_arrays", "INSPIRE_ARRAY_NAMES"]

#: The 17 arrays, in :data:`~ttp_rl.spaces.tactile_robot.INSPIRE_GRIDS` order.
INSPIRE_ARRAY_NAMES: tuple[str, ...] = (
    *(f"{f}_{a}" for f in ("little", "ring", "middle", "index") for a in ("tip", "nail", "pad")),
    "thumb_tip",
    "thumb_nail",
    "thumb_middle",
    "thumb_pad",
    "palm",
)
_GRIDS = {
    **{
        f"{f}_{a}": g
        for f in ("little", "ring", "middle", "index")
        for a, g in (("tip", (3, 3)), ("nail", (12, 8)), ("pad", (10, 8)))
    },
    "thumb_tip": (3, 3),
    "thumb_nail": (12, 8),
    "thumb_middle": (3, 3),
    "thumb_pad": (12, 8),
    "palm": (8, 14),
}
_LINK = {"little": "pinky", "ring": "ring", "middle": "middle", "index": "index"}
_U = (0.0, 0.0, -1.0)  # every finger / thumb array: the link's -z

# Link-frame geometry shared by both hands: name -> (link suffix, origin (m), normal, size
# (u, v) (m), thickness_tol (m)). index and ring use the same meshes.
_TIP_IR = ((0.0435, -0.0098, 0.0), (0.9424, -0.3344, 0.0))
_NAIL_IR = ((0.0194, -0.0083, 0.0), (-0.2449, -0.9696, 0.0), (0.007, 0.020))
_PAD = ((0.0178, -0.0126, 0.0), (-0.083, -0.9965, 0.0), (0.009, 0.020), 2.0e-3)
_FINGERS = {
    "little": ((0.0356, -0.0098, 0.0), (0.9517, -0.307, 0.0),
               (0.0155, -0.0086, 0.0), (-0.2906, -0.9569, 0.0), (0.007, 0.018)),
    "ring": (*_TIP_IR, *_NAIL_IR),
    "middle": ((0.0473, -0.0096, 0.0), (0.9517, -0.307, 0.0),
               (0.0214, -0.0086, 0.0), (-0.2153, -0.9765, 0.0), (0.007, 0.022)),
    "index": (*_TIP_IR, *_NAIL_IR),
}  # fmt: skip
_THUMB = {
    "thumb_tip": ("thumb_distal", (0.0243, -0.0016, 0.0), (0.9671, -0.2545, 0.0),
                  (0.005, 0.005), 2.5e-3),
    "thumb_nail": ("thumb_distal", (0.009, -0.0062, 0.0), (0.0, -1.0, 0.0), (0.007, 0.016),
                   2.0e-3),
    "thumb_middle": ("thumb_proximal", (0.0111, -0.0053, 0.0), (0.1, -0.995, 0.0),
                     (0.008, 0.008), 2.0e-3),
    "thumb_pad": ("thumb_metacarpal", (0.0383, -0.0142, -0.0017), (0.1499, -0.9846, -0.09),
                  (0.007, 0.024), 2.5e-3),
}  # fmt: skip
# the right palm (hand base frame); the left one is its mirror image z -> -z
_PALM = ((-0.009, 0.0616, 0.0171), (-0.034, 0.1929, 0.9806), (1.0, 0.0, 0.0), (0.044, 0.040))


def _unit(v) -> tuple[float, float, float]:
    n = math.sqrt(sum(x * x for x in v))
    return tuple(x / n for x in v)  # type: ignore[return-value]


def _pad(name, link, origin, normal, u, size, tol, reversed_=False) -> TactilePadConfig:
    """A pad with ``normal`` normalised and ``u`` made orthogonal to it (Gram-Schmidt)."""
    n = _unit(normal)
    d = sum(a * b for a, b in zip(u, n))
    u = _unit(tuple(a - d * b for a, b in zip(u, n)))
    return TactilePadConfig(link_name=link, origin=tuple(origin), normal=n, u_axis=u,
                            size=tuple(size), thickness_tol=tol, shape_index=None,
                            grid=_GRIDS[name], name=name,
                            columns_reversed=reversed_)  # fmt: skip


def inspire_cell_arrays(side: str = "right") -> tuple[TactilePadConfig, ...]:
    """The RH56DFTP's 17 arrays on ManiSkill's Inspire hand of ``side`` (``"right"`` /
    ``"left"``), in :data:`~ttp_rl.spaces.tactile_robot.INSPIRE_GRIDS` order (see the module
    docstring for their geometry and cell orientation).

    Returns:
        17 :class:`~ttp_rl.envs.pads.TactilePadConfig` with ``grid = (rows, cols)`` and ``name``
        set (1,062 cells in all).
    """
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    pre = f"{side}_hand_"
    # the projector's column 0 is on the radial (thumb) side: the right hand's frames give
    # ulnar -> radial on the fingers and the palm, so their columns are reversed there
    flip = side == "right"
    pads = []
    for finger, (tip_o, tip_n, nail_o, nail_n, nail_size) in _FINGERS.items():
        last, prox = f"{pre}{_LINK[finger]}_middle", f"{pre}{_LINK[finger]}_proximal"
        pads.append(_pad(f"{finger}_tip", last, tip_o, tip_n, _U, (0.004, 0.004), 2.5e-3, flip))
        pads.append(_pad(f"{finger}_nail", last, nail_o, nail_n, _U, nail_size, 2.0e-3, flip))
        pads.append(_pad(f"{finger}_pad", prox, *_PAD[:2], _U, *_PAD[2:], flip))
    for name, (link, origin, normal, size, tol) in _THUMB.items():
        pads.append(_pad(name, f"{pre}{link}", origin, normal, _U, size, tol))
    origin, normal, u, size = _PALM
    if side == "left":  # mirror z; u = v x n of the mirrored frame = -(mirrored u)
        origin, normal = (*origin[:2], -origin[2]), (*normal[:2], -normal[2])
        u = (-u[0], -u[1], u[2])
    pads.append(_pad("palm", f"{pre}hand_base_link", origin, normal, u, size, 2.0e-3, flip))
    assert tuple(p.name for p in pads) == INSPIRE_ARRAY_NAMES
    return tuple(pads)
