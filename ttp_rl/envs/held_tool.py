"""A tool held in a robot hand, whose press on a surface the hand's tactile arrays feel.

The paper's wiping and peeling tasks hold a sponge or a peeler in the Inspire hand; the hand's
cell arrays feel the tool's press on the surface through the grasp. SAPIEN 3 cannot hold a tool
reliably in a real grasp with the Inspire's convex-hull fingers (not measured yet), so
**a joint stands in for the grasp**. What is simulated:

- the tool is its own dynamic rigid body (its mass, its collision shapes) with contacts against
  everything, the hand's links included;
- a PhysX D6 joint (SAPIEN's drive component) holds it in the frame of one hand link (e.g. the
  Inspire's ``hand_base_link``, which carries the palm array) and **locks five of its six axes**: the
  three rotations and the two translations across ``axis``. What stands in for the grasp is
  this lock: the fingers' friction and squeeze that keep a real tool from slipping or turning;
- the sixth axis, the translation along ``axis`` (the outward normal of the hand face it is held
  against, e.g. the palm's), is free over a stroke of ``[-travel, travel]`` around the seat, with a
  light spring (``stiffness``) pulling the tool into the hand face with ``preload`` newtons (the
  grip's squeeze). The tool's seat (``pose_in_link``) puts its back face on the hand face.
  PhysX does not collide two bodies joined by a joint, so the joint's other body is an
  ``anchor`` link rigidly fixed to the held link (its parent across fixed joints, e.g. the
  wrist): the tool then collides with the held link's face, and its press loads that contact.

So a press of the tool on a surface (a force along ``-axis`` on the tool) is not carried by the
joint: it pushes the tool into the hand face, and the **tool <-> hand contacts carry the press
force** (plus the preload), where the arrays on that face read it (and, where the tool also
touches the fingers, theirs). A pull away from the hand is carried by the spring, then by the
stroke's limit: the tool stays in the hand. Forces across ``axis`` and torques go through the
joint, not the arrays (a real grasp would show shear and torque on the fingers: not simulated).

:func:`build_box_tool` builds a simple tool (a compound of boxes); :class:`HeldTool` makes any
dynamic actor a held tool. Both run on ManiSkill's CPU backend (one sub-scene).

Examples:
    >>> tool = build_box_tool(scene, [((0, 0, 0.01), (0.02, 0.02, 0.01))], mass=0.02,
    ...                       name="sponge")  # doctest: +SKIP
    >>> held = HeldTool(scene, tool, palm_link, wrist_link, pose_in_link=seat,
    ...                 axis=(0, 0, 1))  # doctest: +SKIP
    >>> held.seat()  # at every episode start, after the robot is placed  # doctest: +SKIP
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ttp_rl.envs.vulkan import import_sapien

sapien = import_sapien()

from ttp_rl.envs.contact_events import ContactLoad, body_load  # noqa: E402

__all__ = ["HeldTool", "build_box_tool", "frame_with_x"]


def frame_with_x(axis: Sequence[float]) -> np.ndarray:
    """``[4]`` a quaternion (w, x, y, z) rotating the frame's x onto the unit ``axis`` ``[3]``
    (the shortest rotation; a half turn about z for ``-x``)."""
    a = np.asarray(axis, dtype=np.float64)
    n = float(np.linalg.norm(a))
    if a.shape != (3,) or not n > 1e-9:
        raise ValueError(f"axis must be a non-zero 3-vector, got {axis!r}")
    a = a / n
    x = np.array([1.0, 0.0, 0.0])
    c = float(x @ a)
    if c < -1.0 + 1e-9:
        return np.array([0.0, 0.0, 0.0, 1.0])
    v = np.cross(x, a)
    q = np.array([1.0 + c, *v])
    return q / np.linalg.norm(q)


def build_box_tool(scene, boxes, *, mass: float, name: str, color=(0.9, 0.8, 0.2, 1.0),
                   friction: float = 1.0, initial_pose=None):
    """A dynamic tool made of boxes (a sponge, a peeler's handle and blade).

    Args:
        scene: the ManiSkill scene.
        boxes: ``[(centre (3,), half_size (3,)), ...]`` in the tool's frame (m).

    Keyword Args:
        mass: the tool's mass (kg, > 0); spread by volume over the boxes.
        name: the actor's name.
        color: RGBA of its visual.
        friction: static and dynamic friction of its surface.
        initial_pose: where it is built (``sapien.Pose``; default the origin).

    Returns:
        the ManiSkill ``Actor`` (dynamic).
    """
    boxes = [(tuple(float(c) for c in centre), tuple(float(h) for h in half))
             for centre, half in boxes]
    if not boxes or any(len(c) != 3 or len(h) != 3 or min(h) <= 0 for c, h in boxes):
        raise ValueError(f"build_box_tool {name!r}: boxes must be [(centre[3], half_size[3] > 0)"
                         f", ...], got {boxes!r}")
    if not mass > 0:
        raise ValueError(f"build_box_tool {name!r}: mass must be > 0, got {mass!r}")
    volume = sum(8 * h[0] * h[1] * h[2] for _, h in boxes)
    material = sapien.physx.PhysxMaterial(friction, friction, 0.0)
    render = sapien.render.RenderMaterial(base_color=list(color))
    builder = scene.create_actor_builder()
    for centre, half in boxes:
        pose = sapien.Pose(p=list(centre))
        builder.add_box_collision(pose, half_size=list(half), material=material,
                                  density=mass / volume)
        builder.add_box_visual(pose, half_size=list(half), material=render)
    builder.initial_pose = initial_pose if initial_pose is not None else sapien.Pose()
    return builder.build(name=name)


class HeldTool:
    """A dynamic tool held against a hand link by a spring joint free along one axis.

    Args:
        scene: the ManiSkill scene (CPU backend).
        tool: the tool's ManiSkill ``Actor`` (dynamic).
        link: the hand link it is held against (a ManiSkill ``Link``).
        anchor: the link the joint attaches to: rigidly fixed to ``link`` (only fixed joints
            between them; e.g. its parent), not ``link`` itself (PhysX disables the collisions
            of jointed bodies).

    Keyword Args:
        pose_in_link: the tool frame's pose in the link frame when seated (``sapien.Pose``): its
            back face then lies on the hand face.
        axis: ``[3]`` the free axis in the link frame: the hand face's outward normal (toward the
            tool). A press on the tool pushes it along ``-axis``, into the hand.
        travel: the free stroke (m) along ``axis`` each way from the seat (> 0).
        stiffness: the spring's stiffness along ``axis`` (N/m, > 0).
        preload: the spring's pull into the hand face at the seat (N, >= 0).
        damping: the spring's damping (N s/m; default: critical for the tool's mass).

    Attributes:
        tool_body, link_body: the PhysX components of the tool and the link (for
            :mod:`ttp_rl.envs.contact_events`).
    """

    def __init__(self, scene, tool, link, anchor, *, pose_in_link, axis: Sequence[float] = (0, 0, 1),
                 travel: float = 0.005, stiffness: float = 200.0, preload: float = 0.5,
                 damping: float | None = None) -> None:
        if not travel > 0 or not stiffness > 0 or not preload >= 0:
            raise ValueError(f"HeldTool: need travel > 0, stiffness > 0, preload >= 0; got "
                             f"travel={travel!r}, stiffness={stiffness!r}, preload={preload!r}")
        if damping is not None and not damping >= 0:
            raise ValueError(f"HeldTool: damping must be >= 0, got {damping!r}")
        if preload / stiffness > travel:
            raise ValueError(f"HeldTool: the preload's spring offset {preload / stiffness:.4g} m "
                             f"exceeds the stroke travel={travel!r} m")
        if anchor._objs[0] is link._objs[0]:
            raise ValueError(f"HeldTool: the anchor must be another link than {link.name!r} "
                             "(PhysX does not collide jointed bodies)")
        self.scene, self.tool, self.link, self.anchor = scene, tool, link, anchor
        self.pose_in_link = pose_in_link
        self.axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        self.travel, self.stiffness, self.preload = float(travel), float(stiffness), float(preload)
        self.tool_body = tool._objs[0].find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        if self.tool_body is None:
            raise ValueError(f"HeldTool: the tool {tool.name!r} is not a dynamic actor")
        self.link_body, self.anchor_body = link._objs[0], anchor._objs[0]
        mass = float(self.tool_body.mass)
        self.damping = 2.0 * math.sqrt(stiffness * mass) if damping is None else float(damping)
        # the joint frame: at the seat, its x along axis; the same frame seen from the tool
        self._joint_in_link = sapien.Pose(p=list(pose_in_link.p), q=list(frame_with_x(self.axis)))
        joint_in_tool = pose_in_link.inv() * self._joint_in_link
        self.drive = scene.create_drive(anchor, self._joint_in_anchor(), tool, joint_in_tool)
        self._px = self.drive._objs[0]
        self._px.set_limit_x(-self.travel, self.travel)
        self._px.set_limit_y(0.0, 0.0)
        self._px.set_limit_z(0.0, 0.0)
        self._px.set_limit_twist(0.0, 0.0)
        self._px.set_limit_pyramid(0.0, 0.0, 0.0, 0.0)
        self._px.set_drive_property_x(self.stiffness, self.damping)
        # the spring's rest lies preload / k inside the hand face: at the seat it pulls preload N
        self._px.set_drive_target(sapien.Pose(p=[-self.preload / self.stiffness, 0.0, 0.0]))

    def _joint_in_anchor(self):
        """The joint frame in the anchor's frame (from the two links' poses now)."""
        return self.anchor_body.entity_pose.inv() * self.link_body.entity_pose * self._joint_in_link

    def seat(self) -> None:
        """Put the tool at its seat in the hand, at rest (at an episode's start, once the robot
        is placed)."""
        self._px.set_pose_in_parent(self._joint_in_anchor())
        link_pose = self.link_body.entity_pose
        self.tool_body.entity_pose = link_pose * self.pose_in_link
        self.tool_body.linear_velocity = [0.0, 0.0, 0.0]
        self.tool_body.angular_velocity = [0.0, 0.0, 0.0]

    @property
    def offset(self) -> float:
        """The tool's displacement (m) along ``axis`` from its seat (> 0: away from the hand)."""
        rel = self.link_body.entity_pose * self.pose_in_link
        d = np.asarray(self.tool_body.entity_pose.p, np.float64) - np.asarray(rel.p, np.float64)
        world_axis = _rotate(self.link_body.entity_pose.q, self.axis)
        return float(d @ world_axis)

    @property
    def world_axis(self) -> np.ndarray:
        """``[3]`` the free axis in the world (the hand face's outward normal now)."""
        return _rotate(self.link_body.entity_pose.q, self.axis)

    def grip_load(self, contacts, *, inv_dt: float, hand_bodies=None) -> ContactLoad:
        """The tool's loaded contacts with the hand (``hand_bodies``: the PhysX components of
        the hand's links; default the held link alone): what the hand's arrays can feel."""
        only = (self.link_body,) if hand_bodies is None else tuple(hand_bodies)
        return body_load(contacts, self.tool_body, inv_dt=inv_dt, only=only)

    def surface_load(self, contacts, surface_body, *, inv_dt: float) -> ContactLoad:
        """The tool's loaded contacts with ``surface_body`` (normals into the tool)."""
        return body_load(contacts, self.tool_body, inv_dt=inv_dt, only=(surface_body,))


def _rotate(q, v) -> np.ndarray:
    """``[3]`` the vector ``v`` rotated by the quaternion ``q`` (w, x, y, z)."""
    w, x, y, z = (float(c) for c in q)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return r @ np.asarray(v, dtype=np.float64)
