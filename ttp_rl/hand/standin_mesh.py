"""Geometry and topology of ttp_rl's procedurally generated stand-in right hand.

The mesh is a single disc-topology triangle surface with MANO's counts: 778 vertices and 1538
faces. Euler's formula for a triangulated disc (``F = 2V - 2 - b``) then fixes the wrist
opening at ``b = 16`` boundary vertices (MANO's own wrist loop also has 16 vertices; the 14
triangles that usually close it are a fan over those 16).

Axes of the right stand-in (metres, wrist joint at the origin, flat open hand):

- ``+x`` from the wrist towards the fingers (middle finger along ``+x``),
- ``+y`` out of the palm (palmar side; the back of the hand faces ``-y``),
- ``+z`` towards the thumb (radial side), so ``x, y, z`` is right-handed.

Construction (all in float64 numpy, deterministic):

- the palm is a stack of rings (a 16-vertex wrist ellipse, then 26-vertex rounded rectangles:
  a palmar and a dorsal row of 13 columns each) from the wrist to the finger crotches;
- the last palm ring is tiled by the four finger base loops (4 palmar + 4 dorsal vertices
  each; neighbouring fingers share the crotch edge), so each finger is a tube of octagonal
  rings along its bone axis, closed by a hemispherical cap whose pole is the fingertip vertex;
- the thumb is a tube extruded from a 2 x 4 quad patch on the radial-palmar side of the palm
  (the thenar), along an abducted, palmarly rotated axis (opposed thumb).

Faces are oriented counter-clockwise seen from outside (outward normals).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Skeleton", "StandinMesh", "design_skeleton", "build_standin_mesh"]

# finger blocks along the palm's last ring, ulnar (-z) to radial (+z)
BLOCK_FINGERS: tuple[str, ...] = ("little", "ring", "middle", "index")
_COLS_PER_BLOCK = 3  # quads across one finger's base (4 vertices per row)
_NCOL = 4 * _COLS_PER_BLOCK + 1  # 13 columns per palm row
_RING_PALM = 2 * _NCOL  # 26 vertices per palm ring
_RING_WRIST = 16
_RING_FINGER = 8
_N_PALM_RINGS = 12  # including the knuckle (crotch) ring
_N_FINGER_RINGS = 11  # per finger, caps included, pole excluded
_N_THUMB_RINGS = 12
_N_CAP_RINGS = 2
_PATCH_COLS = (10, 12)  # thumb patch: palm ring indices [10, 12] (palmar row, radial end)
_PATCH_ROWS = (2, 6)  # palm rings [2, 6] (1-based ring numbers)


@dataclass(frozen=True)
class Skeleton:
    """The designed joints of the stand-in right hand, MANO order, metres ``[16, 3]``.

    Attributes:
        joints: joint positions ``[16, 3]``.
        tips: fingertip positions ``[5, 3]`` (thumb, index, middle, ring, little).
        axes: unit bone direction per finger ``{finger: [3]}`` (straight fingers at rest).
        radii: (base, tip) tube radius per finger.
    """

    joints: np.ndarray
    tips: np.ndarray
    axes: dict[str, np.ndarray]
    radii: dict[str, tuple[float, float]]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def design_skeleton() -> Skeleton:
    """Joint positions with adult human proportions (palm ~9 cm long, ~7.5 cm wide)."""
    # finger: (MCP position, splay angle towards +z [rad], segment lengths, radii)
    fingers = {
        "index": ((0.088, 0.0, 0.028), 0.07, (0.040, 0.024, 0.022), (0.0090, 0.0074)),
        "middle": ((0.091, 0.0, 0.0095), 0.0, (0.044, 0.028, 0.023), (0.0093, 0.0076)),
        "ring": ((0.087, 0.0, -0.0095), -0.06, (0.041, 0.027, 0.022), (0.0087, 0.0071)),
        "little": ((0.079, 0.0, -0.0275), -0.14, (0.032, 0.020, 0.020), (0.0078, 0.0064)),
    }
    first_joint = {"index": 1, "middle": 4, "little": 7, "ring": 10, "thumb": 13}
    joints = np.zeros((16, 3))
    tips = np.zeros((5, 3))
    axes: dict[str, np.ndarray] = {}
    radii: dict[str, tuple[float, float]] = {}
    tip_slot = {"thumb": 0, "index": 1, "middle": 2, "ring": 3, "little": 4}
    for name, (mcp, splay, lengths, rad) in fingers.items():
        axis = np.array([np.cos(splay), 0.0, np.sin(splay)])
        j = first_joint[name]
        joints[j] = mcp
        joints[j + 1] = joints[j] + lengths[0] * axis
        joints[j + 2] = joints[j + 1] + lengths[1] * axis
        tips[tip_slot[name]] = joints[j + 2] + lengths[2] * axis
        axes[name], radii[name] = axis, rad
    # thumb: CMC inside the thenar; axis abducted and rotated palmarly (opposed)
    thumb_axis = _unit(np.array([0.62, 0.46, 0.64]))
    cmc = np.array([0.018, 0.0, 0.017])
    lengths = (0.042, 0.032, 0.028)
    joints[13] = cmc
    joints[14] = cmc + lengths[0] * thumb_axis
    joints[15] = joints[14] + lengths[1] * thumb_axis
    tips[0] = joints[15] + lengths[2] * thumb_axis
    axes["thumb"], radii["thumb"] = thumb_axis, (0.0120, 0.0085)
    return Skeleton(joints=joints, tips=tips, axes=axes, radii=radii)


@dataclass(frozen=True)
class StandinMesh:
    """Vertices, faces and the construction labels the skinning and shape code needs.

    Attributes:
        vertices: ``[778, 3]`` float64.
        faces: ``[1538, 3]`` int64, outward oriented.
        part: ``[778]`` int64: -1 palm, else the index into ``PARTS`` (thumb, index, ...).
        arc: ``[778]`` float64 distance along the part's bone axis from its first joint (0 for
            palm vertices).
        wrist_loop: ``[16]`` int64 boundary vertices, in loop order.
        tip_ids: ``[5]`` int64 fingertip (cap pole) vertices: thumb, index, middle, ring, little.
    """

    vertices: np.ndarray
    faces: np.ndarray
    part: np.ndarray
    arc: np.ndarray
    wrist_loop: np.ndarray
    tip_ids: np.ndarray


PARTS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")


_ANGLE_TIE = 1e-9  # rad: angles closer than this are one angle (see _Builder.zipper)


class _Builder:
    def __init__(self) -> None:
        self.verts: list[np.ndarray] = []
        self.part: list[int] = []
        self.arc: list[float] = []
        self.faces: list[tuple[int, int, int]] = []

    def add(self, p: np.ndarray, part: int = -1, arc: float = 0.0) -> int:
        self.verts.append(np.asarray(p, dtype=np.float64))
        self.part.append(part)
        self.arc.append(arc)
        return len(self.verts) - 1

    def zipper(self, loop_a: list[int], loop_b: list[int], axis: np.ndarray) -> None:
        """Triangulate the band between two closed loops, both counter-clockwise about ``axis``
        (``loop_b`` further along ``axis``); ``loop_b`` may be a single apex vertex."""
        pa = np.array([self.verts[i] for i in loop_a])
        pb = np.array([self.verts[i] for i in loop_b])
        ref = pa[0] - pa.mean(0)
        e1 = _unit(ref - ref.dot(axis) * axis)
        e2 = np.cross(axis, e1)

        def params(points: np.ndarray) -> np.ndarray:
            d = points - points.mean(0)
            return np.mod(np.arctan2(d @ e2, d @ e1), 2 * np.pi)

        ta = np.unwrap(params(pa))
        ta = np.concatenate([ta - ta[0], [2 * np.pi]])
        if len(loop_b) == 1:
            for i in range(len(loop_a)):
                self.faces.append((loop_a[i], loop_a[(i + 1) % len(loop_a)], loop_b[0]))
            return
        tb = params(pb)
        start = int(np.argmin(np.minimum(tb, 2 * np.pi - tb)))  # b vertex closest to a[0]
        loop_b = loop_b[start:] + loop_b[:start]
        tb = np.unwrap(np.roll(tb, -start))
        tb = tb - 2 * np.pi * np.floor((tb[0] + np.pi) / (2 * np.pi))
        tb = np.concatenate([tb, [tb[0] + 2 * np.pi]])
        na, nb = len(loop_a), len(loop_b)
        i = j = 0
        while i < na or j < nb:
            # Many a- and b-vertices sit at the same angle by design (rings of equal counts);
            # computed, such a tie differs by an ulp or two whose sign depends on the CPU's
            # arctan2 / dot-product kernels, and it decides the band's diagonal. A tie within
            # _ANGLE_TIE advances along a, so the faces are the same on every CPU (real angle
            # gaps here are >= 0.0098 rad; ties are exact or within 2e-16).
            if j >= nb or (i < na and ta[i + 1] <= tb[j + 1] + _ANGLE_TIE):
                self.faces.append((loop_a[i % na], loop_a[(i + 1) % na], loop_b[j % nb]))
                i += 1
            else:
                self.faces.append((loop_a[i % na], loop_b[(j + 1) % nb], loop_b[j % nb]))
                j += 1


def _palm_section(x: float, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Palmar and dorsal rows (13 points each, ulnar to radial) of the palm ring at ``x``;
    ``t`` in [0, 1] goes from the wrist end to the knuckles."""
    z_u = -0.0305 - 0.0070 * t
    z_r = 0.0295 + 0.0080 * t
    z = np.linspace(z_u, z_r, _NCOL)
    zeta = np.linspace(-1.0, 1.0, _NCOL)
    h_palmar = 0.0150 - 0.0040 * t**2
    h_dorsal = 0.0120 - 0.0025 * t**2
    round_ = 1.0 - 0.55 * np.abs(zeta) ** 6
    xs = np.full(_NCOL, x)
    palmar = np.stack([xs, h_palmar * round_, z], -1)
    dorsal = np.stack([xs, -h_dorsal * round_, z], -1)
    return palmar, dorsal


def _knuckle_section(skel: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the last palm ring, at the finger crotches: columns of block k span finger k."""
    mcp = {"little": skel.joints[7], "ring": skel.joints[10],
           "middle": skel.joints[4], "index": skel.joints[1]}  # fmt: skip
    centers = np.array([mcp[f][2] for f in BLOCK_FINGERS])
    bounds = np.concatenate([[-0.0370], 0.5 * (centers[1:] + centers[:-1]), [0.0375]])
    z = np.concatenate(
        [np.linspace(bounds[k], bounds[k + 1], _COLS_PER_BLOCK + 1)[:-1] for k in range(4)]
        + [[bounds[-1]]]
    )
    xk = np.array([mcp[f][0] for f in BLOCK_FINGERS])
    x = np.interp(z, centers, xk) + 0.013  # crotch level, ~1.3 cm past the MCP line
    zeta = np.zeros(_NCOL)
    for k in range(4):  # per-block rounding so each finger base is a rounded square
        sl = slice(k * _COLS_PER_BLOCK, (k + 1) * _COLS_PER_BLOCK + 1)
        zeta[sl] = np.linspace(-1.0, 1.0, _COLS_PER_BLOCK + 1)
    h = 0.0088 * (1.0 - 0.10 * zeta**2)
    palmar = np.stack([x, h, z], -1)
    dorsal = np.stack([x, -h, z], -1)
    return palmar, dorsal


def _ring_frame(axis: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``u`` (towards ``up``, orthogonal to ``axis``) and ``w = axis x u`` (so ``u x w = axis``)."""
    u = _unit(up - up.dot(axis) * axis)
    return u, np.cross(axis, u)


def _tube(
    b: _Builder,
    base_loop: list[int],
    part: int,
    origin: np.ndarray,
    axis: np.ndarray,
    s_values: np.ndarray,
    radii: np.ndarray,
    up: np.ndarray,
    n_rings: int,
    flatten: float = 0.88,
) -> int:
    """Rings along ``origin + s axis`` (``n_rings`` of them, the last ``_N_CAP_RINGS`` forming a
    hemispherical cap), zipped to ``base_loop``; returns the pole (tip) vertex."""
    u, w = _ring_frame(axis, up)
    phis = np.deg2rad(-67.5 + 45.0 * np.arange(_RING_FINGER))
    n_tube = n_rings - _N_CAP_RINGS
    r_tip = radii[-1]
    prev = base_loop
    cap_angles = np.deg2rad(np.linspace(0, 90, _N_CAP_RINGS + 2)[1:-1])
    for i in range(n_rings):
        if i < n_tube:
            s, r = s_values[i], radii[i]
        else:
            a = cap_angles[i - n_tube]
            s, r = s_values[-1] + r_tip * np.sin(a), r_tip * np.cos(a)
        c = origin + s * axis
        ring = [b.add(c + r * (flatten * np.cos(p) * u + np.sin(p) * w), part, s) for p in phis]
        b.zipper(prev, ring, axis)
        prev = ring
    pole = b.add(origin + (s_values[-1] + r_tip) * axis, part, s_values[-1] + r_tip)
    b.zipper(prev, [pole], axis)
    return pole


def build_standin_mesh(skel: Skeleton | None = None) -> StandinMesh:
    """Build the stand-in right hand mesh (778 vertices, 1538 faces, 16-vertex wrist loop)."""
    skel = design_skeleton() if skel is None else skel
    b = _Builder()
    x_axis = np.array([1.0, 0.0, 0.0])
    # wrist ring: an ellipse in the y-z plane, counter-clockwise about +x (y -> z)
    phi = 2 * np.pi * np.arange(_RING_WRIST) / _RING_WRIST - np.pi / 2 - np.pi / _RING_WRIST
    wrist = [b.add((-0.006, 0.0160 * np.cos(p), 0.0285 * np.sin(p))) for p in phi]
    # palm rings: order [p_0 .. p_12, d_12 .. d_0] is counter-clockwise about +x
    rings: list[list[int]] = []
    x_positions = np.linspace(0.004, 0.086, _N_PALM_RINGS - 1)
    for r in range(_N_PALM_RINGS):
        if r < _N_PALM_RINGS - 1:
            palmar, dorsal = _palm_section(x_positions[r], r / (_N_PALM_RINGS - 1))
        else:
            palmar, dorsal = _knuckle_section(skel)
        pts = np.concatenate([palmar, dorsal[::-1]])
        ring = []
        for k, p in enumerate(pts):
            interior = (
                _PATCH_ROWS[0] < r + 1 < _PATCH_ROWS[1] and _PATCH_COLS[0] < k < _PATCH_COLS[1]
            )
            ring.append(-1 if interior else b.add(p))
        rings.append(ring)
    b.zipper(wrist, rings[0], x_axis)
    for r in range(_N_PALM_RINGS - 1):
        a_ring, c_ring = rings[r], rings[r + 1]
        for k in range(_RING_PALM):
            k1 = (k + 1) % _RING_PALM
            in_patch = (
                _PATCH_ROWS[0] <= r + 1 < _PATCH_ROWS[1] and _PATCH_COLS[0] <= k < _PATCH_COLS[1]
            )
            if not in_patch:
                b.faces.append((a_ring[k], a_ring[k1], c_ring[k1]))
                b.faces.append((a_ring[k], c_ring[k1], c_ring[k]))
    knuckle = rings[-1]
    tip_ids = np.zeros(5, dtype=np.int64)
    first_joint = {"index": 1, "middle": 4, "little": 7, "ring": 10}
    for blk, finger in enumerate(BLOCK_FINGERS):
        c0 = blk * _COLS_PER_BLOCK
        cols = range(c0, c0 + _COLS_PER_BLOCK + 1)
        base = [knuckle[c] for c in cols] + [knuckle[_RING_PALM - 1 - c] for c in reversed(cols)]
        mcp, axis = skel.joints[first_joint[finger]], skel.axes[finger]
        length = np.linalg.norm(skel.tips[PARTS.index(finger)] - mcp)
        r0, r1 = skel.radii[finger]
        n_tube = _N_FINGER_RINGS - _N_CAP_RINGS
        s_base = float(np.mean([(b.verts[i] - mcp) @ axis for i in base]))
        s = np.linspace(s_base + 0.006, length - r1, n_tube)
        radii = r0 + (r1 - r0) * (s / length)
        tip_ids[PARTS.index(finger)] = _tube(
            b,
            base,
            PARTS.index(finger),
            mcp,
            axis,
            s,
            radii,
            np.array([0.0, 1.0, 0.0]),
            _N_FINGER_RINGS,
        )
    # thumb patch boundary, counter-clockwise seen from outside
    (c_lo, c_hi), (r_lo, r_hi) = _PATCH_COLS, (_PATCH_ROWS[0] - 1, _PATCH_ROWS[1] - 1)
    loop = [rings[r_lo][c] for c in range(c_lo, c_hi + 1)]
    loop += [rings[r][c_hi] for r in range(r_lo + 1, r_hi + 1)]
    loop += [rings[r_hi][c] for c in range(c_hi - 1, c_lo - 1, -1)]
    loop += [rings[r][c_lo] for r in range(r_hi - 1, r_lo, -1)]
    cmc, t_axis = skel.joints[13], skel.axes["thumb"]
    t_len = np.linalg.norm(skel.tips[0] - cmc)
    r0, r1 = skel.radii["thumb"]
    n_tube = _N_THUMB_RINGS - _N_CAP_RINGS
    s = np.linspace(0.038, t_len - r1, n_tube)
    radii = r0 + (r1 - r0) * ((s - s[0]) / (s[-1] - s[0]))
    tip_ids[0] = _tube(
        b, loop, 0, cmc, t_axis, s, radii, np.array([0.0, 0.0, -1.0]), _N_THUMB_RINGS, 0.85
    )
    return StandinMesh(
        vertices=np.array(b.verts),
        faces=np.array(b.faces, dtype=np.int64),
        part=np.array(b.part, dtype=np.int64),
        arc=np.array(b.arc),
        wrist_loop=np.array(wrist, dtype=np.int64),
        tip_ids=tip_ids,
    )
