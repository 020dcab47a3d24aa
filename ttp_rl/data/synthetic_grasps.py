"""Grasps for the synthetic generator, found numerically on the hand mesh and the object.

Every grasp is solved in the *right hand's* frame of the scene (a left-hand pose is its mirror
image, :func:`mirror_path`): a hand orientation, a wrist position where the open hand clears the
table and the object, and per-finger curls closed until each finger touches (analytic signed
distance below :data:`TOUCH`, plus a small squeeze) or would enter the table. The kinds:

- ``top``: palm down over the object, the object under the middle finger's PIP joint, the
  thumb beside the palm (fingers only, as the first generator did);
- ``pinch`` / ``tripod``: the thumb opposed (:mod:`ttp_rl.data.synthetic_motion`), the object
  under the point where the thumb tip meets the index tip (tripod: the index and middle tips);
  only those fingers close, the others stay tucked;
- ``power``: palm down on the object (the open hand lowered until its palm is within
  :data:`PALM_GAP` of it, inside HOI-Tac's 5 mm contact distance), then every finger and the
  opposed thumb wrap it;
- ``side``: the palm against the object's +x face (one hand of a two-handed hold; the other is
  its mirror), fingers pointing away from the viewer, then the fingers and thumb wrap.

Contacts are never painted: the generator labels them afterwards from the same geometry
(:func:`ttp_rl.data.hoi_tac.vertex_contacts`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ttp_rl.data.primitives import Primitive
from ttp_rl.data.synthetic_motion import HandRig, orientation

__all__ = ["GRASPS", "TOUCH", "PALM_GAP", "OPEN_CURL", "Grasp", "world_sd", "first_clear",
           "solve_grasp", "mirror_path", "mirror_pose", "MIRROR"]

GRASPS: tuple[str, ...] = ("top", "pinch", "tripod", "power", "side")
TOUCH = 0.002  # m: a finger "touches" when its closest vertex is this close
PALM_GAP = 0.003  # m: the power grasp's palm-to-object gap
OPEN_CURL = 0.05
_SQUEEZE = 0.04  # extra curl after touching
_TUCKED = 0.4  # curl of the ring and little fingers in a pinch or tripod
_THUMB_CURL = 0.1  # the opposed thumb's curl while it closes by opposition
_PRESHAPE = 0.3  # a pinch's index (and tripod's middle) curl before closing
#: the reflection x -> -x that maps the right hand's scene to the left hand's
MIRROR = np.diag([-1.0, 1.0, 1.0])
_FINGERS = {"top": (1, 2, 3, 4), "pinch": (0, 1), "tripod": (0, 1, 2), "power": (0, 1, 2, 3, 4),
            "side": (0, 1, 2, 3, 4)}


@dataclass(frozen=True)
class Grasp:
    """A solved grasp (right-hand frame of the scene): wrist ``position [3]``, hand
    ``rotation [3, 3]``, the ``open`` and ``closed`` curls ``[5]`` and the thumb ``opposition``."""

    kind: str
    position: np.ndarray
    rotation: np.ndarray
    open: np.ndarray
    closed: np.ndarray
    opposition: float


def world_sd(shapes: Sequence[Primitive], poses: Sequence[np.ndarray],
             vertices: torch.Tensor) -> torch.Tensor:
    """Signed distance ``[N, V]`` of vertices ``[N, V, 3]`` to the nearest of the objects."""
    out = None
    for shape, pose in zip(shapes, poses):
        rot = torch.as_tensor(pose[:3, :3], dtype=vertices.dtype)
        local = (vertices - torch.as_tensor(pose[:3, 3], dtype=vertices.dtype)) @ rot  # [N, V, 3]
        sd = shape.signed_distance(local)
        out = sd if out is None else torch.minimum(out, sd)
    return out


def first_clear(rig: HandRig, shapes, poses, rotation: np.ndarray, start: np.ndarray,
                curl: np.ndarray, *, along: np.ndarray, span: float, opposition: float = 0.0,
                clearance: float = 0.004, check_object: bool = True) -> np.ndarray:
    """The first wrist position ``start + s * along`` (``s`` from 0 to ``span``) at which the hand
    is ``clearance`` away from the table and (if ``check_object``) the objects."""
    s = np.linspace(0.0, span, 64)
    pos = start[None] + s[:, None] * along[None]  # [64, 3]
    # a rigid shift of the wrist moves every vertex by the same offset: pose once, then shift
    verts0, _, _ = rig.pose(start[None], rotation[None], curl[None], np.array([opposition]))
    verts = verts0 + torch.as_tensor(pos - start, dtype=verts0.dtype)[:, None]  # [64, 778, 3]
    clear = verts[..., 2].amin(dim=1) > clearance  # [64]
    if check_object:
        clear &= world_sd(shapes, poses, verts).amin(dim=1) > clearance
    clear_np = clear.numpy()
    return pos[int(np.argmax(clear_np))] if clear_np.any() else pos[-1]


def _close(rig: HandRig, shapes, poses, position, rotation, base: np.ndarray,
           fingers: Sequence[int], *, oppose: bool) -> tuple[np.ndarray, float]:
    """``(curls [5], opposition)``: each finger of ``fingers`` closed from ``base`` until it
    touches an object (+ squeeze) or would enter the table; the others keep ``base``. With
    ``oppose`` the thumb closes by opposition (0 -> 1, its curl held at :data:`_THUMB_CURL`):
    curling an opposed thumb turns its tip away from the fingers."""
    levels = np.linspace(0.0, 1.0, 24)
    n = len(levels)
    out, opposition = base.copy(), 0.0
    for f in fingers:
        curl = np.repeat(out[None], n, 0)
        opp = np.zeros(n)
        if f == 0 and oppose:
            curl[:, 0], opp = _THUMB_CURL, levels
            sweep = levels
        else:
            curl[:, f] = base[f] + levels * (1.0 - base[f])  # [24, 5]
            sweep = curl[:, f]
        verts, _, _ = rig.pose(np.repeat(position[None], n, 0), np.repeat(rotation[None], n, 0),
                               curl, opp)
        mask = rig.finger_vertices[f]
        sd = world_sd(shapes, poses, verts).numpy()[:, mask].min(axis=1)  # [24]
        z = verts[..., 2].numpy()[:, mask].min(axis=1)
        touch, blocked = sd < TOUCH, z < 0.002
        limit = sweep[max(int(np.argmax(blocked)) - 1, 0)] if blocked.any() else 1.0
        if touch.any() and (not blocked.any() or np.argmax(touch) < np.argmax(blocked)):
            value = min(sweep[int(np.argmax(touch))] + _SQUEEZE, limit)
        else:
            value = min(0.7, limit)
        if f == 0 and oppose:
            out[0], opposition = _THUMB_CURL, float(value)
        else:
            out[f] = value
    return out, opposition


def _keypoint_offset(rig: HandRig, rotation, curl, opposition, keypoints) -> np.ndarray:
    """World offset ``[3]`` from the wrist to the mean of ``keypoints`` in this hand pose."""
    _, kps, _ = rig.pose(np.zeros((1, 3)), rotation[None], curl[None], np.array([opposition]))
    kp = kps[0].double().numpy()
    return kp[list(keypoints)].mean(axis=0) - kp[0]


def solve_grasp(kind: str, rig: HandRig, shape: Primitive, pose: np.ndarray, *, yaw: float,
                others: Sequence[tuple[Primitive, np.ndarray]] = ()) -> Grasp:
    """Solve a grasp of ``kind`` (:data:`GRASPS`) on ``shape`` at world ``pose [4, 4]``, the hand
    turned by ``yaw`` about z; ``others``: more objects the hand must clear (not grasp)."""
    if kind not in GRASPS:
        raise ValueError(f"grasp kind {kind!r} is unknown; expected one of {list(GRASPS)}")
    shapes, poses = [shape, *(s for s, _ in others)], [pose, *(p for _, p in others)]
    centre = pose[:3, 3]
    top = np.array([centre[0], centre[1], centre[2] + shape.half_height])
    up = np.array([0.0, 0.0, 1.0])
    fwd = np.array([np.sin(yaw), np.cos(yaw), 0.0])
    if kind == "side":
        rot = orientation((0.0, 1.0, 0.0), (-1.0, 0.0, 0.0))  # palm facing -x, fingers +y
        open_curl = np.zeros(5)  # flat: the palm meets the face first
        # the palm centre on the object's centre line, at least 6 cm up (the hand is 9 cm wide)
        inside = np.array([centre[0], centre[1], max(centre[2], 0.06)]) - rig.palm_offset(rot)
        pos = first_clear(rig, shapes, poses, rot, inside, open_curl, along=np.array([1.0, 0, 0]),
                          span=0.2, clearance=PALM_GAP)
    elif kind == "power":
        rot = orientation(fwd + np.array([0.0, 0.0, 0.08]), (0.0, 0.0, -1.0))
        open_curl = np.zeros(5)  # flat, the fingers raised a little: the palm meets it first
        below = top - rig.palm_offset(rot) - 0.03 * up
        pos = first_clear(rig, shapes, poses, rot, below, open_curl, along=up, span=0.2,
                          clearance=PALM_GAP)
    elif kind == "top":
        rot = orientation(0.98 * fwd + np.array([0.0, 0.0, -0.2]), (0.0, 0.0, -1.0))
        open_curl = np.full(5, OPEN_CURL)
        below = top - rig.palm_offset(rot, grasp=True) - 0.04 * up
        pos = first_clear(rig, shapes, poses, rot, below, open_curl, along=up, span=0.2)
    else:  # pinch / tripod: the object under the opposed thumb's meeting point
        rot = orientation(fwd + np.array([0.0, 0.0, -0.45]), (0.0, 0.0, -1.0))
        # the fingers a pinch leaves out stay relaxed (curled further, their knuckles would be
        # the hand's lowest points and hold it above the object)
        open_curl = np.array([_THUMB_CURL, _PRESHAPE, _PRESHAPE, _TUCKED, _TUCKED])
        meet = (16, 17, 18)  # the thumb, index and middle tips: where a pinch closes too
        mid = np.array([_THUMB_CURL, 0.5, 0.5, _TUCKED, _TUCKED])  # where the tips meet
        offset = _keypoint_offset(rig, rot, mid, 1.0, meet)
        grip = np.array([centre[0], centre[1], centre[2] + 0.2 * shape.half_height])
        # the pre-shaped hand (thumb not yet opposed) clear of the table and the object
        pos = first_clear(rig, shapes, poses, rot, grip - offset, open_curl, along=up, span=0.2)
    oppose = kind != "top"
    closed, opposition = _close(rig, shapes, poses, pos, rot, open_curl, _FINGERS[kind],
                                oppose=oppose)
    return Grasp(kind, pos, rot, open_curl, closed, opposition)


def mirror_path(position: np.ndarray, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A right-hand path (``position [T, 3]``, hand-frame ``rotation [T, 3, 3]``) mirrored to the
    left hand: ``x -> -x``; the hand frame's forward and normal are reflected and its side
    (``normal x forward``) recomputed, so ``rotation' = M R diag(1, -1, 1)``."""
    flip = np.diag([1.0, -1.0, 1.0])
    return position @ MIRROR.T, MIRROR @ rotation @ flip


def mirror_pose(pose: np.ndarray) -> np.ndarray:
    """An object pose ``[..., 4, 4]`` mirrored (``M P M``: a proper rigid transform again)."""
    m4 = np.eye(4)
    m4[:3, :3] = MIRROR
    return m4 @ pose @ m4
