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
           "PEELER", "ROBOT_ROOT", "column_normal", "tcp_rotation", "blade_tcp_position"]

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
