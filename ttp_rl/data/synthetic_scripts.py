"""Motion scripts of the synthetic generator: a spec -> per-frame poses of the hands and objects.

:func:`script_episode` writes each verb of :data:`ttp_rl.data.synthetic_tasks.VERBS` as
keyframes of the acting hand in the right hand's frame of the scene (grasps from
:func:`ttp_rl.data.synthetic_grasps.solve_grasp`), interpolates them with the minimum-jerk
profile, and, for a left-hand episode, mirrors hand paths and object poses (``x -> -x``) before
posing the left hand model. A held object follows the holding hand rigidly between its grab and
release frames (pushed: translated with the hand). Two-handed verbs: ``lift`` with both hands
(each palm on a side of a large box, the left the mirror of the right) and ``hold`` (the left
hand holds the object by its side, the right hand's fingertips stroke its top).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ttp_rl.data.synthetic_grasps import (
    OPEN_CURL,
    Grasp,
    first_clear,
    mirror_path,
    mirror_pose,
    solve_grasp,
)
from ttp_rl.data.synthetic_motion import HandRig, Keyframe, interpolate_keyframes, orientation
from ttp_rl.data.synthetic_tasks import EpisodeSpec

__all__ = ["HandMotion", "EpisodeMotion", "script_episode"]

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class HandMotion:
    """One hand's scripted motion: wrist ``position [T, 3]``, hand frame ``rotation [T, 3, 3]``,
    ``curl [T, 5]``, ``opposition [T]``, the posed ``vertices [T, 778, 3]`` and ``keypoints
    [T, 21, 3]`` (torch, world) and its MANO parameters (``[T, *]``)."""

    position: np.ndarray
    rotation: np.ndarray
    curl: np.ndarray
    opposition: np.ndarray
    vertices: torch.Tensor
    keypoints: torch.Tensor
    mano: dict[str, torch.Tensor]


@dataclass(frozen=True)
class EpisodeMotion:
    """A scripted episode: the hands in it (``"right"`` / ``"left"``), the object's pose
    ``[T, 4, 4]`` and the target's (``stack`` / ``insert``; else ``None``)."""

    hands: dict[str, HandMotion]
    object_pose: np.ndarray
    target_pose: np.ndarray | None

    @property
    def num_frames(self) -> int:
        return int(self.object_pose.shape[0])


@dataclass
class _Path:
    """Keyframes of one hand plus the frames it holds the object (``follow``: rigid /
    translate / none)."""

    keys: list[Keyframe]
    grab: int = -1
    release: int = -1
    follow: str = "none"


def _pose_at(xy, z, yaw=0.0) -> np.ndarray:
    pose = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    pose[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    pose[:3, 3] = (xy[0], xy[1], z)
    return pose


def _start(spec: EpisodeSpec) -> Keyframe:
    rot = orientation((np.sin(spec.start_yaw), np.cos(spec.start_yaw), 0.25), (-0.3, 0.0, -1.0))
    return Keyframe(0, np.array(spec.start_position), rot, np.full(5, spec.start_curl))


def _approach(spec: EpisodeSpec, g: Grasp, *, lead: np.ndarray | None = None) -> list[Keyframe]:
    """Start, above (or beside) the grasp, at it open, at it closed (frame ``r + 11``)."""
    r = spec.reach_frames
    lead = 0.06 * _UP if lead is None else lead
    return [_start(spec), Keyframe(r, g.position + lead, g.rotation, g.open),
            Keyframe(r + 6, g.position, g.rotation, g.open),
            Keyframe(r + 11, g.position, g.rotation, g.closed, g.opposition)]


def _at(k: Keyframe, frame: int, *, move=None, curl=None, rotation=None,
        opposition=None) -> Keyframe:
    """``k`` moved by ``move`` at ``frame`` (optionally another curl / rotation / opposition)."""
    return Keyframe(frame, k.position + (0.0 if move is None else move), k.rotation if rotation is None else rotation,
                    k.curl if curl is None else curl,
                    k.opposition if opposition is None else opposition)


def _release(k: Keyframe, frame: int, lift: float) -> list[Keyframe]:
    """Open the hand at ``frame + 4`` and withdraw ``lift`` up by ``frame + 10``."""
    open_k = _at(k, frame + 4, curl=np.full(5, OPEN_CURL), opposition=0.0)
    return [open_k, _at(open_k, frame + 10, move=lift * _UP)]


def _stroke(spec, rig, shape, pose, frame: int, *, others=()) -> tuple[list[Keyframe], int]:
    """Three fingertip strokes along the object's top (peel-like), from ``frame``."""
    fwd = np.array([np.sin(spec.approach_yaw), np.cos(spec.approach_yaw), 0.0])
    rot = orientation(fwd + np.array([0.0, 0.0, -0.35]), (0.0, 0.0, -1.0))
    curl = np.array([0.3, 0.35, 0.35, 0.6, 0.6])
    _, kps, _ = rig.pose(np.zeros((1, 3)), rot[None], curl[None])
    tips = kps[0, [17, 18]].double().numpy().mean(axis=0) - kps[0, 0].double().numpy()
    top = pose[:3, 3] + shape.half_height * _UP
    start = top - tips - 0.5 * spec.amount * fwd
    shapes, poses = [shape, *(s for s, _ in others)], [pose, *(p for _, p in others)]
    touch = first_clear(rig, shapes, poses, rot, start - 0.03 * _UP, curl, along=_UP, span=0.12,
                        clearance=0.002) - 0.001 * _UP  # pressed 1 mm
    keys, f = [], frame
    for _ in range(3):
        keys += [Keyframe(f, touch + 0.03 * _UP, rot, curl), Keyframe(f + 4, touch, rot, curl),
                 Keyframe(f + 10, touch + spec.amount * fwd, rot, curl)]
        f += 13
    keys.append(Keyframe(f, touch + spec.amount * fwd + 0.06 * _UP, rot, curl))
    return keys, f


def _single(spec: EpisodeSpec, rig: HandRig, obj0: np.ndarray, target) -> _Path:
    """The acting hand's path of a one-handed verb (right hand's frame)."""
    v, r, a = spec.verb, spec.reach_frames, spec.amount
    others = [] if target is None else [target]
    if v == "push":
        return _push(spec, rig, obj0)
    if v == "peel":
        keys, _ = _stroke(spec, rig, spec.shape, obj0, r, others=others)
        return _Path([_start(spec), *keys])
    g = solve_grasp(spec.grasp, rig, spec.shape, obj0, yaw=spec.approach_yaw, others=others)
    keys = _approach(spec, g)
    c, held = r + 11, keys[-1]
    path = _Path(keys, grab=c - 1, follow="rigid")
    if v in ("grasp", "pinch"):
        up = (0.01 if v == "grasp" else a) * _UP
        keys += [_at(held, c + 4, move=up), _at(held, c + 8, move=up), _at(held, c + 12)]
        path.release = c + 12
        keys += _release(held, c + 12, 0.07)
    elif v == "lift":
        keys += [_at(held, c + 12, move=a * _UP), _at(held, c + 16, move=(a + 0.01) * _UP)]
        path.release = 10**6
    elif v in ("place", "move", "stack", "insert"):
        if v == "place":
            d = np.array([0.0, a, 0.0])
        elif v == "move":
            d = np.array([-a if spec.direction == "left" else a, 0.0, 0.0])
        else:  # on (stack) or 1.5 cm into (insert) the target
            tshape, tpose = target
            d = tpose[:3, 3] - obj0[:3, 3]
            d[2] = 2 * tshape.half_height - (0.015 if v == "insert" else 0.0)
        lift = d[2] + 0.06
        slow = 12 if v == "insert" else 6
        keys += [_at(held, c + 6, move=lift * _UP),
                 _at(held, c + 17, move=np.array([d[0], d[1], lift])),
                 _at(held, c + 17 + slow, move=d)]
        path.release = c + 17 + slow
        keys += _release(keys[-1], path.release, 0.09)
    elif v == "pour":
        lifted = _at(held, c + 8, move=0.1 * _UP)
        tilt = Rotation.from_rotvec(a * g.rotation[:, 0]).as_matrix() @ g.rotation
        keys += [lifted, _at(lifted, c + 18, rotation=tilt), _at(lifted, c + 24, rotation=tilt),
                 _at(lifted, c + 32), _at(held, c + 38)]
        path.release = c + 38
        keys += _release(held, c + 38, 0.08)
    elif v in ("wipe", "erase"):
        side = np.array([1.0, 0.0, 0.0])
        f = c
        for k in range(4):  # slide out and back twice, pressed on the table
            f += 6
            keys.append(_at(held, f, move=(a if k % 2 == 0 else -0.2 * a) * side))
        path.release, path.follow = f, "rigid"
        keys += _release(keys[-1], f, 0.08)
    elif v == "squeeze":
        tight = np.minimum(g.closed + 0.12, 1.0)
        keys += [_at(held, c + 4, curl=tight, opposition=min(g.opposition + 0.12, 1.0)),
                 _at(held, c + 8), _at(held, c + 12, curl=tight,
                                        opposition=min(g.opposition + 0.12, 1.0)),
                 _at(held, c + 16)]
        path.follow = "none"
        keys += _release(held, c + 16, 0.07)
    elif v == "fold":
        turn = Rotation.from_rotvec(-1.1 * g.rotation[:, 1]).as_matrix() @ g.rotation
        keys += [_at(held, c + 6, move=0.05 * _UP),
                 _at(held, c + 14, move=np.array([0.0, -a, 0.05]), rotation=turn),
                 _at(held, c + 20, move=np.array([0.0, -a, 0.02]), rotation=turn)]
        path.release = c + 20
        keys += _release(keys[-1], c + 20, 0.07)
    else:
        raise ValueError(f"verb {v!r} has no one-handed script")
    return path


def _push(spec: EpisodeSpec, rig: HandRig, obj0: np.ndarray) -> _Path:
    yaw, r = spec.approach_yaw, spec.reach_frames
    top = obj0[:3, 3] + spec.shape.half_height * _UP
    rot = orientation((0.45 * np.sin(yaw), 0.45 * np.cos(yaw), -1.0),
                      (np.sin(yaw), np.cos(yaw), 0.45))
    curl = np.full(5, OPEN_CURL + 0.15)
    direction = np.array([np.sin(yaw), np.cos(yaw), 0.0])
    guess = np.array([top[0], top[1], max(spec.shape.half_height, 0.03)]) - rig.palm_offset(rot)
    # rise until clear of the table, then back off (against the push) until clear of the object
    base = first_clear(rig, [spec.shape], [obj0], rot, guess - 0.04 * _UP, curl, along=_UP,
                       span=0.12, check_object=False)
    back = first_clear(rig, [spec.shape], [obj0], rot, base, curl, along=-direction, span=0.2)
    touch = back + 0.006 * direction
    d = spec.amount * direction
    keys = [_start(spec), Keyframe(r, back - 0.05 * direction + 0.03 * _UP, rot, curl),
            Keyframe(r + 5, touch, rot, curl), Keyframe(r + 19, touch + d, rot, curl),
            Keyframe(r + 26, touch + d + np.array([0.0, -0.08, 0.06]), rot,
                     np.full(5, OPEN_CURL))]
    return _Path(keys, grab=r + 5, release=r + 19, follow="translate")


def _follow(path: _Path, position, rotation, obj0: np.ndarray, object_pose: np.ndarray) -> None:
    """Move ``object_pose [T, 4, 4]`` with the hand over the path's held frames (in place)."""
    t_max = object_pose.shape[0] - 1
    if path.follow == "none" or path.grab < 0:
        return
    hand = np.repeat(np.eye(4)[None], t_max + 1, 0)  # world-from-hand per frame
    hand[:, :3, :3], hand[:, :3, 3] = rotation, position
    last = min(path.release, t_max)
    for t in range(path.grab, last + 1):
        if path.follow == "rigid":
            object_pose[t] = hand[t] @ np.linalg.inv(hand[path.grab]) @ obj0
        else:
            object_pose[t, :3, 3] = obj0[:3, 3] + (position[t] - position[path.grab]) * [1, 1, 0]
    object_pose[last + 1:] = object_pose[last]


def _hand(rig: HandRig, position, rotation, curl, opposition) -> HandMotion:
    verts, kps, mano = rig.pose(position, rotation, curl, opposition)
    return HandMotion(position, rotation, curl, opposition, verts, kps, mano)


def script_episode(spec: EpisodeSpec, rigs: dict[str, HandRig]) -> EpisodeMotion:
    """Script ``spec``'s hand(s) and object(s) (see the module docstring); ``rigs``: side ->
    :class:`HandRig` (``"right"`` always; ``"left"`` for left-hand and two-handed episodes)."""
    right = rigs["right"]
    two = spec.side == "both"
    # two-handed verbs are scripted about the object's centre line, then shifted to it
    xy = (0.0, spec.object_xy[1]) if two else spec.object_xy
    obj0 = _pose_at(xy, spec.shape.half_height, spec.object_yaw)
    target = None
    if spec.target is not None:
        target = (spec.target, _pose_at(spec.target_xy, spec.target.half_height))
    paths: dict[str, _Path] = {}
    if spec.verb == "lift" and two:
        g = solve_grasp("side", right, spec.shape, obj0, yaw=0.0)
        keys = _approach(spec, g, lead=np.array([0.06, 0.0, 0.02]))
        c, held = spec.reach_frames + 11, keys[-1]
        keys += [_at(held, c + 12, move=spec.amount * _UP),
                 _at(held, c + 16, move=(spec.amount + 0.01) * _UP)]
        paths["right"] = _Path(keys, grab=c - 1, release=10**6, follow="rigid")
        paths["left"] = _Path(keys)  # mirrored below
    elif spec.verb == "hold":
        g = solve_grasp("side", right, spec.shape, obj0, yaw=0.0)
        paths["left"] = _Path(_approach(spec, g, lead=np.array([0.06, 0.0, 0.02])))
        keys, _ = _stroke(spec, right, spec.shape, obj0, spec.reach_frames + 14)
        paths["right"] = _Path([_start(spec), *keys])
    else:
        paths[spec.side] = _single(spec, right, obj0, target)
    end = max(k.frame for p in paths.values() for k in p.keys) + 2
    object_pose = np.repeat(obj0[None], end, 0)
    hands = {}
    for side, path in paths.items():
        position, rotation, curl, opp = interpolate_keyframes(path.keys, end)
        _follow(path, position, rotation, obj0, object_pose)
        if side == "left":  # scripted as a right hand: mirror it
            position, rotation = mirror_path(position, rotation)
        hands[side] = (position, rotation, curl, opp)
    target_pose = None if target is None else np.repeat(target[1][None], end, 0)
    if spec.side == "left":
        object_pose = mirror_pose(object_pose)
        target_pose = None if target_pose is None else mirror_pose(target_pose)
    if two:
        shift = np.array([spec.object_xy[0], 0.0, 0.0])
        object_pose[:, :3, 3] += shift
        hands = {s: (p + shift, *rest) for s, (p, *rest) in hands.items()}
    return EpisodeMotion({s: _hand(rigs[s], *h) for s, h in hands.items()}, object_pose,
                         target_pose)
