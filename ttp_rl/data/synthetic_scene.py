"""The synthetic generator's tabletop scene, rendered offscreen by MuJoCo.

One MuJoCo model holds a textured table, one kinematic (mocap) body per primitive kind, and the
hand: a 778-vertex mesh geom whose vertices (and normals) are rewritten every frame and re-uploaded
to the GL context with ``mujoco.mjr_uploadMesh``. Nothing is simulated: the generator scripts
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


def _scene_xml(faces: np.ndarray, vertices: np.ndarray, width: int, height: int) -> str:
    hx, hy, hz = TABLE_HALF_EXTENTS
    xy = " ".join(f"{v:.6f}" for v in look_at_xyaxes(_EGO_POS, _EGO_TARGET))
    pos = " ".join(f"{v:.4f}" for v in _EGO_POS)
    vert = " ".join(f"{v:.6f}" for v in vertices.reshape(-1))
    face = " ".join(str(int(i)) for i in faces.reshape(-1))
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
    <mesh name="hand" vertex="{vert}" face="{face}"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" pos="0.3 -0.3 1.5" dir="-0.2 0.3 -1"
           diffuse="0.55 0.55 0.55" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor"
          contype="0" conaffinity="0"/>
    <geom name="table" type="box" pos="0 0 {-hz}" size="{hx} {hy} {hz}" material="table"
          contype="0" conaffinity="0"/>
    <geom name="hand" type="mesh" mesh="hand" material="skin" rgba="0.93 0.76 0.64 1"
          contype="0" conaffinity="0" mass="0.4"/>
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


class SyntheticScene:
    """Offscreen MuJoCo renderer of a hand mesh, one primitive object and a table.

    Args:
        faces: int ``[F, 3]``: the hand mesh's triangles (e.g. the hand model's faces).
        rest_vertices: float ``[V, 3]``: any valid pose of the hand mesh (to compile the model).

    Keyword Args:
        width: image width in pixels.
        height: image height in pixels.

    Examples:
        >>> scene = SyntheticScene(faces, verts, width=64, height=64)  # doctest: +SKIP
        >>> scene.set_object(Primitive("sphere", (0.04,)), rgba=(1, 0, 0, 1))  # doctest: +SKIP
        >>> rgb = scene.render(hand_vertices, object_pose)  # uint8 [64, 64, 3]  # doctest: +SKIP
    """

    def __init__(
        self, faces: np.ndarray, rest_vertices: np.ndarray, *, width: int = 64, height: int = 64
    ) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco

        self._mj = mujoco
        faces = np.asarray(faces, dtype=np.int64)
        rest = np.asarray(rest_vertices, dtype=np.float64)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"faces must have shape [F, 3], got {list(faces.shape)}")
        if rest.ndim != 2 or rest.shape[1] != 3 or faces.max() >= rest.shape[0]:
            raise ValueError(
                f"rest_vertices must have shape [V, 3] with V > max face index {int(faces.max())},"
                f" got {list(rest.shape)}"
            )
        self.model = mujoco.MjModel.from_xml_string(_scene_xml(faces, rest, width, height))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._hand_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "hand")
        self._hand_mesh = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MESH, "hand")
        self._table_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
        adr, num = m.mesh_vertadr[self._hand_mesh], m.mesh_vertnum[self._hand_mesh]
        if num != rest.shape[0]:
            raise RuntimeError(
                f"MuJoCo compiled the hand mesh to {num} vertices, expected {rest.shape[0]} "
                "(unreferenced or duplicate vertices are dropped by MuJoCo; pass a clean mesh)"
            )
        self._vert_slice = slice(int(adr), int(adr + num))
        nadr, nnum = m.mesh_normaladr[self._hand_mesh], m.mesh_normalnum[self._hand_mesh]
        self._normal_slice = slice(int(nadr), int(nadr + nnum))
        fadr, fnum = m.mesh_faceadr[self._hand_mesh], m.mesh_facenum[self._hand_mesh]
        self._faces = np.asarray(m.mesh_face[fadr : fadr + fnum], dtype=np.int64)
        facenormal = np.asarray(m.mesh_facenormal[fadr : fadr + fnum], dtype=np.int64)
        # which vertex each stored normal belongs to (MuJoCo may store one normal per corner)
        self._normal_vertex = np.zeros(int(nnum), dtype=np.int64)
        self._normal_vertex[facenormal.reshape(-1)] = self._faces.reshape(-1)
        # the vertices written per frame are world coordinates: put the geom frame at the origin
        m.geom_pos[self._hand_geom] = 0.0
        m.geom_quat[self._hand_geom] = (1.0, 0.0, 0.0, 0.0)
        m.geom_rbound[self._hand_geom] = 10.0
        self._obj_body = {
            kind: m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obj_{kind}")]
            for kind in PRIMITIVE_KINDS
        }
        self._obj_geom = {
            kind: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"obj_{kind}")
            for kind in PRIMITIVE_KINDS
        }
        self._kind: str | None = None
        try:
            self._renderer: Any = mujoco.Renderer(m, height, width)
        except mujoco.FatalError as err:
            raise RuntimeError(
                f"MuJoCo could not create an offscreen GL context ({err}); set MUJOCO_GL=egl "
                "before mujoco is first imported (importing ttp_rl first does it)"
            ) from err
        self.width, self.height = width, height

    def set_object(self, primitive: Primitive, *, rgba: tuple[float, ...]) -> None:
        """Show ``primitive`` (hiding the other kinds) with colour ``rgba`` (4 floats in [0, 1])."""
        if len(rgba) != 4:
            raise ValueError(f"rgba must have 4 values, got {rgba!r}")
        for mocap in self._obj_body.values():
            self.data.mocap_pos[mocap] = _PARK
        geom = self._obj_geom[primitive.kind]
        self.model.geom_size[geom, : len(primitive.size)] = primitive.size
        self.model.geom_rbound[geom] = primitive.radius_xy + primitive.half_height
        self.model.geom_rgba[geom] = rgba
        self._kind = primitive.kind

    def set_table_rgba(self, rgba: tuple[float, ...]) -> None:
        """Tint the table texture (``rgba`` multiplies the wood texture)."""
        self.model.geom_rgba[self._table_geom] = rgba

    def render(self, hand_vertices: np.ndarray, object_pose: np.ndarray) -> np.ndarray:
        """Render one egocentric frame.

        Args:
            hand_vertices: float ``[V, 3]``: the posed hand mesh in the world frame.
            object_pose: float ``[4, 4]``: world-from-object transform of the shown primitive.

        Returns:
            uint8 ``[H, W, 3]``.
        """
        if self._kind is None:
            raise RuntimeError("SyntheticScene.render called before set_object")
        mj, m, d = self._mj, self.model, self.data
        verts = np.asarray(hand_vertices, dtype=np.float64)
        if verts.shape != (self._vert_slice.stop - self._vert_slice.start, 3):
            raise ValueError(f"hand_vertices must have shape [V, 3], got {list(verts.shape)}")
        m.mesh_vert[self._vert_slice] = verts
        m.mesh_normal[self._normal_slice] = _vertex_normals(verts, self._faces)[self._normal_vertex]
        mocap = self._obj_body[self._kind]
        d.mocap_pos[mocap] = object_pose[:3, 3]
        quat = np.zeros(4)
        mj.mju_mat2Quat(quat, np.ascontiguousarray(object_pose[:3, :3], dtype=np.float64).ravel())
        d.mocap_quat[mocap] = quat
        mj.mj_kinematics(m, d)
        mj.mj_camlight(m, d)
        ctx = self._renderer._mjr_context
        mj.mjr_uploadMesh(m, ctx, self._hand_mesh)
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
