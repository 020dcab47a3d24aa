"""Primitive object shapes with exact analytic signed distances (HOI-Tac's fast path).

The synthetic generator's objects are boxes, spheres, cylinders and capsules. For them the
hand-to-object distance of the HOI-Tac pipeline has a closed form, which is orders of magnitude
faster than a trimesh proximity query on the tessellated shape; :meth:`Primitive.to_trimesh` gives
the tessellated mesh that the general path (:func:`ttp_rl.data.hoi_tac.trimesh_signed_distance`)
uses, and the two are tested to agree.

Conventions (the same as MuJoCo's geom ``size``, so a :class:`Primitive` maps 1:1 to a geom):

- every shape is centred at the origin of its own frame, its axis along ``+z``;
- ``box``: ``size = (hx, hy, hz)``, half extents;
- ``sphere``: ``size = (r,)``;
- ``cylinder``: ``size = (r, h)``, radius and half height;
- ``capsule``: ``size = (r, h)``, radius and half length of the inner segment (total half
  height ``r + h``).

Signed distances are positive outside, negative inside (the opposite of trimesh's sign).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    import trimesh

__all__ = ["PRIMITIVE_KINDS", "Primitive", "transform_points", "invert_pose"]

#: kind -> number of size parameters.
PRIMITIVE_KINDS: dict[str, int] = {"box": 3, "sphere": 1, "cylinder": 2, "capsule": 2}


@dataclass(frozen=True)
class Primitive:
    """An analytic primitive shape in its own frame.

    Args:
        kind: one of :data:`PRIMITIVE_KINDS` (``"box"``, ``"sphere"``, ``"cylinder"``,
            ``"capsule"``).
        size: MuJoCo-style size parameters (see the module docstring), metres, all > 0.

    Examples:
        >>> import torch
        >>> s = Primitive("sphere", (0.05,))
        >>> s.signed_distance(torch.tensor([[0.0, 0.0, 0.1]]))
        tensor([0.0500])
    """

    kind: str
    size: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.kind not in PRIMITIVE_KINDS:
            raise ValueError(
                f"Primitive kind {self.kind!r} is unknown; expected one of {list(PRIMITIVE_KINDS)}"
            )
        n = PRIMITIVE_KINDS[self.kind]
        if len(self.size) != n or not all(float(s) > 0 for s in self.size):
            raise ValueError(
                f"Primitive {self.kind!r} needs {n} positive size parameter(s), got {self.size!r}"
            )
        object.__setattr__(self, "size", tuple(float(s) for s in self.size))

    @property
    def half_height(self) -> float:
        """Half of the shape's extent along its ``z`` axis (its resting height above a table)."""
        if self.kind == "box":
            return self.size[2]
        if self.kind == "sphere":
            return self.size[0]
        if self.kind == "cylinder":
            return self.size[1]
        return self.size[0] + self.size[1]

    @property
    def radius_xy(self) -> float:
        """The largest horizontal distance from the axis to the surface."""
        if self.kind == "box":
            return float((self.size[0] ** 2 + self.size[1] ** 2) ** 0.5)
        return self.size[0]

    def signed_distance(self, points: torch.Tensor) -> torch.Tensor:
        """Exact signed distance of ``points`` (in the shape's frame) to its surface.

        Args:
            points: float ``[*B, 3]``.

        Returns:
            float ``[*B]``: positive outside, negative inside, metres.
        """
        if points.shape[-1] != 3:
            raise ValueError(f"points must have shape [*B, 3], got {list(points.shape)}")
        s = self.size
        if self.kind == "sphere":
            return points.norm(dim=-1) - s[0]
        if self.kind == "box":
            half = points.new_tensor(s)
            q = points.abs() - half  # [*B, 3]
            outside = q.clamp(min=0).norm(dim=-1)
            inside = q.max(dim=-1).values.clamp(max=0)
            return outside + inside
        if self.kind == "cylinder":
            radial = points[..., :2].norm(dim=-1) - s[0]
            axial = points[..., 2].abs() - s[1]
            q = torch.stack([radial, axial], dim=-1)  # [*B, 2]
            return q.clamp(min=0).norm(dim=-1) + q.max(dim=-1).values.clamp(max=0)
        # capsule: distance to the inner segment minus the radius
        z = points[..., 2].clamp(-s[1], s[1])
        closest = torch.stack([torch.zeros_like(z), torch.zeros_like(z), z], dim=-1)  # [*B, 3]
        return (points - closest).norm(dim=-1) - s[0]

    def to_trimesh(self, *, resolution: int = 48) -> trimesh.Trimesh:
        """The tessellated shape as a watertight :class:`trimesh.Trimesh` in the shape's frame.

        Keyword Args:
            resolution: segments around curved surfaces (spheres use an icosphere of comparable
                density).
        """
        import trimesh

        s = self.size
        if self.kind == "box":
            return trimesh.creation.box(extents=[2 * s[0], 2 * s[1], 2 * s[2]])
        if self.kind == "sphere":
            subdiv = 3 if resolution <= 48 else 4
            return trimesh.creation.icosphere(subdivisions=subdiv, radius=s[0])
        if self.kind == "cylinder":
            return trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=resolution)
        return trimesh.creation.capsule(
            height=2 * s[1], radius=s[0], count=[resolution, resolution]
        )


def invert_pose(pose: torch.Tensor) -> torch.Tensor:
    """Invert rigid transforms.

    Args:
        pose: float ``[*B, 4, 4]`` (rotation + translation, last row ``0 0 0 1``).

    Returns:
        float ``[*B, 4, 4]``.
    """
    rot = pose[..., :3, :3]
    trans = pose[..., :3, 3:]
    rot_t = rot.transpose(-1, -2)
    out = torch.zeros_like(pose)
    out[..., :3, :3] = rot_t
    out[..., :3, 3:] = -rot_t @ trans  # [*B, 3, 1]
    out[..., 3, 3] = 1.0
    return out


def transform_points(pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply rigid transforms to point sets.

    Args:
        pose: float ``[*B, 4, 4]`` mapping frame A to frame B (``p_B = R p_A + t``).
        points: float ``[*B, N, 3]`` in frame A.

    Returns:
        float ``[*B, N, 3]`` in frame B.
    """
    rot = pose[..., :3, :3]
    trans = pose[..., :3, 3]
    return points @ rot.transpose(-1, -2) + trans.unsqueeze(-2)  # [*B, N, 3]
