"""The synthetic generator's tabletop scene, rendered offscreen by MuJoCo.

One MuJoCo model holds a textured table, one kinematic (mocap) body per primitive kind (so an
episode shows up to four objects, of distinct kinds), and the hands: per hand a 778-vertex mesh
geom whose vertices (and normals) are rewritten every frame and re-uploaded to the GL context
with ``mujoco.mjr_uploadMesh`` (a hand absent from a frame is moved below the floor). Nothing is simulated: the generator scripts
every pose; MuJoCo is only the renderer. The scene is built once and reused across episodes
(object size, colour and the table tint are model fields that change per episode), so the EGL
context is created once.

World frame: ``z`` up, the table top at ``z = 0`` centred at the origin, the egocentric camera
behind the table edge at ``-y`` looking towards ``+y`` and down (a head-mounted view).

``MUJOCO_GL`` defaults to ``egl`` (the only headless backend that works on the project machines,
see the platform notes); set it yourself before the first import of mujoco to pick another.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ttp_rl.data.primitives import PRIMITIVE_KINDS, Primitive

__all__ = ["TABLE_HALF_EXTENTS", "EGO_CAMERA", "SyntheticScene", "look_at_xyaxes"]

#: Half extents (x, y, thickness) of the table top, metres.
TABLE_HALF_EXTENTS: tuple[float, float, float] = (0.45, 0.35, 0.02)
#: Name of the egocentric camera.
EGO_CAMERA: str = "ego"
_EGO_POS = np.array([0.03, -0.33, 0.38])
_EGO_TARGET = np.array([0.0, 0.03, 0.0])
_PARK = (0.0, 0.0, -5.0)  # where unused object bodies wait, below the floor


def look_at_xyaxes(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo camera ``xyaxes`` (camera x then y axis, world frame) for a camera at ``eye``.

    Args:
        eye: float ``[3]``; target: float ``[3]`` (world ``z`` is up).

    Returns:
        float ``[6]``.
    """
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    x_axis = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    x_axis = x_axis / np.linalg.norm(x_axis)
    y_axis = np.cross(x_axis, forward)
    return np.concatenate([x_axis, y_axis])


def _scene_xml(hands: Mapping[str, tuple[np.ndarray, np.ndarray]], width: int, height: int) -> str:
    hx, hy, hz = TABLE_HALF_EXTENTS
    xy = " ".join(f"{v:.6f}" for v in look_at_xyaxes(_EGO_POS, _EGO_TARGET))
    pos = " ".join(f"{v:.4f}" for v in _EGO_POS)
    meshes, geoms = [], []
    for side, (faces, vertices) in hands.items():
        vert = " ".join(f"{v:.6f}" for v in vertices.reshape(-1))
        face = " ".join(str(int(i)) for i in faces.reshape(-1))
        meshes.append(f'<mesh name="hand_{side}" vertex="{vert}" face="{face}"/>')
        geoms.append(f'<geom name="hand_{side}" type="mesh" mesh="hand_{side}" material="skin" '
                     f'rgba="0.93 0.76 0.64 1" contype="0" conaffinity="0" mass="0.4"/>')
    bodies = []
    for kind in PRIMITIVE_KINDS:
        size = {"box": "0.03 0.03 0.03", "sphere": "0.03", "cylinder": "0.03 0.03",
                "capsule": "0.03 0.03"}[kind]
        bodies.append(
            f'<body name="obj_{kind}" mocap="true" pos="{_PARK[0]} {_PARK[1]} {_PARK[2]}">'
            f'<geom name="obj_{kind}" type="{kind}" size="{size}" rgba="1 0 0 1" '
            f'contype="0" conaffinity="0" material="object"/></body>'
        )
    return f"""
<mujoco model="ttp_rl_synthetic_tabletop">
  <compiler inertiafromgeom="false"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{width}" offheight="{height}" fovy="62"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
  </visual>
  <asset>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.47 0.32"
             rgb2="0.55 0.41 0.27" width="256" height="256" mark="random" random="0.08"
             markrgb="0.40 0.29 0.18"/>
    <material name="table" texture="wood" texrepeat="6 6"/>
    <texture name="floor" type="2d" builtin="flat" rgb1="0.35 0.36 0.38" width="64"
             height="64" mark="random" random="0.2" markrgb="0.3 0.3 0.3"/>
    <material name="floor" texture="floor" texrepeat="4 4"/>
    <material name="object" specular="0.3" shininess="0.3"/>
    <material name="skin" specular="0.1" shininess="0.1"/>
    {"".join(meshes)}
  </asset>
  <worldbody>
    <light name="sun" directional="true" pos="0.3 -0.3 1.5" dir="-0.2 0.3 -1"
           diffuse="0.55 0.55 0.55" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor"
          contype="0" conaffinity="0"/>
    <geom name="table" type="box" pos="0 0 {-hz}" size="{hx} {hy} {hz}" material="table"
          contype="0" conaffinity="0"/>
    {"".join(geoms)}
    {"".join(bodies)}
    <camera name="{EGO_CAMERA}" pos="{pos}" xyaxes="{xy}" fovy="54"/>
  </worldbody>
</mujoco>
"""


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals: ``[V, 3]`` from vertices ``[V, 3]`` and faces ``[F, 3]``."""
    tri = vertices[faces]  # [F, 3, 3]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # [F, 3]
    vn = np.zeros_like(vertices)
    for c in range(3):
        np.add.at(vn, faces[:, c], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.maximum(norm, 1e-12)


class _HandMesh:
    """Where one hand's mesh lives in the compiled model (vertex / normal slices, faces)."""

    def __init__(self, mujoco, m, side: str, num_vertices: int) -> None:
        self.geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"hand_{side}")
        self.mesh = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MESH, f"hand_{side}")
        adr, num = m.mesh_vertadr[self.mesh], m.mesh_vertnum[self.mesh]
        if num != num_vertices:
            raise RuntimeError(
                f"MuJoCo compiled the {side} hand mesh to {num} vertices, expected "
                f"{num_vertices} (unreferenced or duplicate vertices are dropped by MuJoCo; pass "
                "a clean mesh)"
            )
        self.vert = slice(int(adr), int(adr + num))
        nadr, nnum = m.mesh_normaladr[self.mesh], m.mesh_normalnum[self.mesh]
        self.normal = slice(int(nadr), int(nadr + nnum))
        fadr, fnum = m.mesh_faceadr[self.mesh], m.mesh_facenum[self.mesh]
        self.faces = np.asarray(m.mesh_face[fadr : fadr + fnum], dtype=np.int64)
        facenormal = np.asarray(m.mesh_facenormal[fadr : fadr + fnum], dtype=np.int64)
        # which vertex each stored normal belongs to (MuJoCo may store one normal per corner)
        self.normal_vertex = np.zeros(int(nnum), dtype=np.int64)
        self.normal_vertex[facenormal.reshape(-1)] = self.faces.reshape(-1)
        # the vertices written per frame are world coordinates: put the geom frame at the origin
        m.geom_pos[self.geom] = 0.0
        m.geom_quat[self.geom] = (1.0, 0.0, 0.0, 0.0)
        m.geom_rbound[self.geom] = 10.0


class SyntheticScene:
    """Offscreen MuJoCo renderer of the hands, primitive objects and a table.

    Args:
        hands: side (``"right"`` / ``"left"``) -> ``(faces int [F, 3], rest_vertices float
            [V, 3])``: each hand mesh's triangles and any valid pose (to compile the model).

    Keyword Args:
        width: image width in pixels.
        height: image height in pixels.

    Examples:
        >>> scene = SyntheticScene({"right": (faces, verts)}, width=64, height=64)  # doctest: +SKIP
        >>> scene.set_objects([(Primitive("sphere", (0.04,)), (1, 0, 0, 1))])  # doctest: +SKIP
        >>> rgb = scene.render({"right": hand_vertices}, [object_pose])  # [64, 64, 3]  # doctest: +SKIP
    """

    def __init__(self, hands: Mapping[str, tuple[np.ndarray, np.ndarray]], *, width: int = 64,
                 height: int = 64) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco

        self._mj = mujoco
        clean = {}
        for side, (faces, rest) in hands.items():
            faces = np.asarray(faces, dtype=np.int64)
            rest = np.asarray(rest, dtype=np.float64)
            if faces.ndim != 2 or faces.shape[1] != 3:
                raise ValueError(f"{side} hand: faces must have shape [F, 3], got "
                                 f"{list(faces.shape)}")
            if rest.ndim != 2 or rest.shape[1] != 3 or faces.max() >= rest.shape[0]:
                raise ValueError(
                    f"{side} hand: rest_vertices must have shape [V, 3] with V > max face index "
                    f"{int(faces.max())}, got {list(rest.shape)}"
                )
            clean[side] = (faces, rest)
        if not clean:
            raise ValueError("SyntheticScene needs at least one hand mesh")
        self.model = mujoco.MjModel.from_xml_string(_scene_xml(clean, width, height))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._hands = {side: _HandMesh(mujoco, m, side, rest.shape[0])
                       for side, (_, rest) in clean.items()}
        self._rest = {side: rest for side, (_, rest) in clean.items()}
        self._table_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
        self._obj_body = {
            kind: m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obj_{kind}")]
            for kind in PRIMITIVE_KINDS
        }
        self._obj_geom = {
            kind: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"obj_{kind}")
            for kind in PRIMITIVE_KINDS
        }
        self._kinds: list[str] | None = None
        try:
            self._renderer: Any = mujoco.Renderer(m, height, width)
        except mujoco.FatalError as err:
            raise RuntimeError(
                f"MuJoCo could not create an offscreen GL context ({err}); set MUJOCO_GL=egl "
                "before mujoco is first imported (importing ttp_rl first does it)"
            ) from err
        self.width, self.height = width, height

    def set_objects(self, objects: Sequence[tuple[Primitive, tuple[float, ...]]]) -> None:
        """Show ``objects`` (``(primitive, rgba)`` each, of distinct kinds; the others hidden)."""
        kinds = [p.kind for p, _ in objects]
        if len(set(kinds)) != len(kinds) or not kinds:
            raise ValueError(f"the scene shows one object of each kind; got kinds {kinds}")
        for mocap in self._obj_body.values():
            self.data.mocap_pos[mocap] = _PARK
        for primitive, rgba in objects:
            if len(rgba) != 4:
                raise ValueError(f"rgba must have 4 values, got {rgba!r}")
            geom = self._obj_geom[primitive.kind]
            self.model.geom_size[geom, : len(primitive.size)] = primitive.size
            self.model.geom_rbound[geom] = primitive.radius_xy + primitive.half_height
            self.model.geom_rgba[geom] = rgba
        self._kinds = kinds

    def set_table_rgba(self, rgba: tuple[float, ...]) -> None:
        """Tint the table texture (``rgba`` multiplies the wood texture)."""
        self.model.geom_rgba[self._table_geom] = rgba

    def render(self, hands: Mapping[str, np.ndarray], object_poses: Sequence[np.ndarray]
               ) -> np.ndarray:
        """Render one egocentric frame.

        Args:
            hands: side -> float ``[V, 3]``, the posed hand mesh in the world frame; a hand of
                the scene not given is hidden.
            object_poses: float ``[4, 4]`` world-from-object per object of :meth:`set_objects`.

        Returns:
            uint8 ``[H, W, 3]``.
        """
        if self._kinds is None:
            raise RuntimeError("SyntheticScene.render called before set_objects")
        if len(object_poses) != len(self._kinds):
            raise ValueError(f"{len(object_poses)} object poses for the {len(self._kinds)} "
                             f"objects shown ({self._kinds})")
        unknown = set(hands) - set(self._hands)
        if unknown:
            raise ValueError(f"hands {sorted(unknown)} are not in the scene {sorted(self._hands)}")
        mj, m, d = self._mj, self.model, self.data
        ctx = self._renderer._mjr_context
        for side, mesh in self._hands.items():
            if side in hands:
                verts = np.asarray(hands[side], dtype=np.float64)
                if verts.shape != self._rest[side].shape:
                    raise ValueError(f"{side} hand vertices must have shape "
                                     f"{list(self._rest[side].shape)}, got {list(verts.shape)}")
            else:  # absent: below the floor
                verts = self._rest[side] + np.asarray(_PARK)
            m.mesh_vert[mesh.vert] = verts
            m.mesh_normal[mesh.normal] = _vertex_normals(verts, mesh.faces)[mesh.normal_vertex]
            mj.mjr_uploadMesh(m, ctx, mesh.mesh)
        for kind, pose in zip(self._kinds, object_poses):
            mocap = self._obj_body[kind]
            d.mocap_pos[mocap] = pose[:3, 3]
            quat = np.zeros(4)
            mj.mju_mat2Quat(quat, np.ascontiguousarray(pose[:3, :3], dtype=np.float64).ravel())
            d.mocap_quat[mocap] = quat
        mj.mj_kinematics(m, d)
        mj.mj_camlight(m, d)
        self._renderer.update_scene(d, camera=EGO_CAMERA)
        return self._renderer.render().copy()

    def close(self) -> None:
        """Free the GL context (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> SyntheticScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
