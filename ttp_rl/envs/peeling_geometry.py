"""The Peeling tasks' nominal geometry: where the vegetable lies, its skin grid's span, the
peeler in the hand, and the tcp pose that puts the blade on a skin column.

Plain Python / numpy (no sapien): the tasks (:mod:`ttp_rl.envs.tasks.peeling`) build from it and
the scripted experts (:mod:`ttp_rl.envs.experts.peeling`) plan with it; an expert may use these
nominal constants, never an episode's draw.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["VEGETABLE_AXIS", "VEGETABLE_X", "NOMINAL_RADIUS", "NOMINAL_LENGTH", "SKIN_THETA",
           "PEELER", "ROBOT_ROOT", "column_normal", "tcp_rotation", "blade_tcp_position",
           "TOP_SKIN_THETA", "HAND_PEELER", "hand_tool_rotation", "hand_tcp_rotation",
           "hand_blade_in_tcp", "hand_blade_tcp_position"]

#: the vegetable's nominal axis: (y, z) of the line along x it lies on (world, m)
VEGETABLE_AXIS = (0.0, 0.12)
#: the x of its middle (world, m)
VEGETABLE_X = 0.02
#: the nominal vegetable (the in-distribution ranges' middles)
NOMINAL_RADIUS, NOMINAL_LENGTH = 0.022, 0.12
#: the skin grid's angular span (rad): theta from +y (the side the robot's peeler reaches)
#: towards +z
SKIN_THETA = (-math.radians(30.0), math.radians(30.0))
#: the panda's base (world, m); its root frame is the world's, translated
ROBOT_ROOT = (-0.615, 0.0, 0.0)
#: the gripper's peeler in the tcp's frame (tcp z: out of the fingers, y: the fingers' closing
#: axis): the handle's half size and centre, the blade (a capsule along the tcp's z) centre,
#: radius and half-length (m), the mass (kg)
PEELER = dict(handle_half=(0.008, 0.007, 0.03), handle_centre=(0.0, 0.0, 0.02),
              blade_centre=(0.0, 0.016, 0.065), blade_radius=0.0015, blade_half=0.01,
              mass=0.05)


def column_normal(theta: float) -> np.ndarray:
    """``[3]`` the skin's outward normal at column angle ``theta`` (world)."""
    return np.array([0.0, math.cos(theta), math.sin(theta)])


def tcp_rotation(theta: float) -> np.ndarray:
    """``[3, 3]`` the tcp's rotation (world) pointing down (z = world -z, y = world -y),
    rolled by ``theta`` about world x: its y axis is then ``-column_normal(theta)``."""
    c, s = math.cos(theta), math.sin(theta)
    roll = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return roll @ np.diag([1.0, -1.0, -1.0])


def blade_tcp_position(x: float, theta: float, standoff: float, radius: float,
                       axis_y: float = VEGETABLE_AXIS[0]) -> np.ndarray:
    """``[3]`` the tcp position (world) that puts the blade's edge ``standoff`` outside a
    vegetable of ``radius`` (axis at ``axis_y``, nominal height) on the skin column ``theta``,
    at ``x`` along the axis, with the tcp at :func:`tcp_rotation` ``(theta)``."""
    axis = np.array([x, axis_y, VEGETABLE_AXIS[1]])
    blade = axis + column_normal(theta) * (radius + PEELER["blade_radius"] + standoff)
    return blade - tcp_rotation(theta) @ np.asarray(PEELER["blade_centre"])


# -- the Inspire hand's peeler (Peeling-v1): a palm-down stroke on the vegetable's top ----------
#: the skin grid's span for a palm-down hand: the top +-30 deg (the gripper's span turned by 90)
TOP_SKIN_THETA = (math.radians(60.0), math.radians(120.0))
#: the hand's peeler in its seat frame on the palm array (x: the palm's outward normal, y: the
#: array's u (across the palm, toward the thumb), z: along the palm toward the fingers; origin
#: on the array's face): a handle lying on the palm (half size, its back face at x = 0), a blade
#: (a capsule along y) ``blade_x`` out of the palm under its middle, its radius and half-length
#: (m); the mass (kg) and the principal moments of inertia about the handle's centre (kg m^2; a
#: 14 cm peeler's: the blade 4.5 cm off the palm needs them, see ``PeelingInspireEnv``)
HAND_PEELER = dict(handle_half=(0.006, 0.018, 0.009), blade_x=0.045, blade_radius=0.0015,
                   blade_half=0.01, mass=0.06, inertia=(1e-4, 1e-4, 1e-4))


def _hand_frames() -> tuple[np.ndarray, np.ndarray]:
    """The seat frame's axes ``[3, 3]`` (columns) and origin ``[3]`` in the tcp's frame (from
    the palm array's placement and the Inspire tcp; plain data)."""
    from ttp_rl.envs.robots.inspire_arrays import inspire_cell_arrays
    from ttp_rl.envs.robots.panda_inspire import TCP_IN_HAND_BASE

    palm = inspire_cell_arrays("right")[-1]
    # hand base -> tcp: tcp x = base y (distal), y = -base x, z = base z (out of the palm)
    to_tcp = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    n, u = np.asarray(palm.normal), np.asarray(palm.u_axis)
    axes = to_tcp @ np.stack([n, u, np.cross(n, u)], axis=1)
    origin = to_tcp @ (np.asarray(palm.origin) - np.asarray(TCP_IN_HAND_BASE))
    return axes, origin


def hand_blade_in_tcp() -> np.ndarray:
    """``[3]`` the hand peeler's blade centre in the tcp's frame (m)."""
    axes, origin = _hand_frames()
    return origin + axes[:, 0] * HAND_PEELER["blade_x"]


def hand_tool_rotation(theta: float) -> np.ndarray:
    """``[3, 3]`` the seat frame's rotation (world) stroking skin column ``theta``: its x (the
    palm normal) along the column's inward normal, its y (the blade) along the column's
    tangent across the axis, its z (the fingers) along world +x."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[0.0, 0.0, 1.0], [-c, s, 0.0], [-s, -c, 0.0]])


def hand_tcp_rotation(theta: float) -> np.ndarray:
    """``[3, 3]`` the tcp's rotation (world) that puts the hand's seat frame at
    :func:`hand_tool_rotation` ``(theta)`` (palm down on the top for ``theta = pi / 2``)."""
    axes, _ = _hand_frames()
    return hand_tool_rotation(theta) @ axes.T


def hand_blade_tcp_position(x: float, theta: float, standoff: float, radius: float,
                            axis: tuple[float, float] = VEGETABLE_AXIS) -> np.ndarray:
    """``[3]`` the tcp position (world) that puts the hand peeler's blade edge ``standoff``
    outside a vegetable of ``radius`` (its axis at ``axis`` = (y, z)) on the skin column
    ``theta``, at ``x`` along the axis, with the tcp at :func:`hand_tcp_rotation` ``(theta)``."""
    centre = np.array([x, *axis])
    blade = centre + column_normal(theta) * (radius + HAND_PEELER["blade_radius"] + standoff)
    return blade - hand_tcp_rotation(theta) @ hand_blade_in_tcp()
