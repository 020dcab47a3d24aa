"""The synthetic generator's task distribution: objects, verbs, instructions and motion scripts.

An episode is one right hand and one primitive object on the table. :func:`sample_episode_spec`
draws the object (shape, size class, colour, placement), the verb and the hand's start pose;
:func:`script_episode` turns a spec into per-frame hand poses (through keyframes, see
:mod:`ttp_rl.data.synthetic_motion`) and object poses. Verbs:

- ``grasp``: reach, close the fingers on the object, hold, open, withdraw;
- ``lift``: reach, grasp, lift 10-16 cm, hold;
- ``move left`` / ``move right``: grasp, lift, carry 12-18 cm sideways, put down, release;
- ``place``: grasp, lift, carry to the back of the table, put down, release;
- ``push``: fingers behind the object, push it 8-14 cm forward, withdraw.

Grasps are found numerically: the open hand (palm down, the object under the middle finger's PIP
joint) is lowered over the object until it would touch it or the table, then each finger curls
until it touches (analytic signed distance), plus a small squeeze, so contacts concentrate on the
distal segments and fingertips. The object follows the wrist rigidly while held (pushed: translated with the hand).
Nothing is simulated; the scripts are kinematic and deterministic given the spec.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ttp_rl.data.primitives import Primitive
from ttp_rl.data.synthetic_motion import HandRig, Keyframe, interpolate_keyframes, orientation

__all__ = [
    "VERBS",
    "SHAPES",
    "COLOURS",
    "EpisodeSpec",
    "EpisodeMotion",
    "sample_episode_spec",
    "instruction",
    "script_episode",
]

#: verb -> sampling weight (grasp dominates, as in the paper's prefix statistics).
VERBS: dict[str, float] = {
    "grasp": 0.24, "lift": 0.2, "push": 0.16, "move left": 0.13, "move right": 0.13, "place": 0.14,
}  # fmt: skip
#: shape kind -> noun in the instruction.
SHAPES: dict[str, str] = {"box": "box", "sphere": "ball", "cylinder": "cylinder", "capsule": "capsule"}
#: colour name -> RGBA.
COLOURS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.7, 0.2, 1.0),
    "blue": (0.1, 0.25, 0.9, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
    "purple": (0.55, 0.15, 0.75, 1.0),
    "white": (0.92, 0.92, 0.92, 1.0),
    "orange": (0.98, 0.5, 0.05, 1.0),
    "cyan": (0.1, 0.8, 0.85, 1.0),
}
_OPEN_CURL = 0.05
_TOUCH = 0.002  # m: a finger "touches" when its closest vertex is this close
_SQUEEZE = 0.04  # extra curl after touching


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything random about one episode (sampled by :func:`sample_episode_spec`)."""

    verb: str
    shape: Primitive
    size_word: str
    colour: str
    object_xy: tuple[float, float]
    object_yaw: float
    table_rgba: tuple[float, float, float, float]
    start_position: tuple[float, float, float]
    start_yaw: float
    start_curl: float
    approach_yaw: float
    amount: float  # verb-specific distance (lift height, carry or push distance), m
    reach_frames: int


@dataclass(frozen=True)
class EpisodeMotion:
    """A scripted episode: hand poses, object poses and MANO parameters per frame.

    Attributes:
        position, rotation, curl: wrist ``[T, 3]``, hand frame ``[T, 3, 3]``, curls ``[T, 5]``.
        object_pose: float ``[T, 4, 4]`` world-from-object.
        vertices: float ``[T, 778, 3]``; keypoints: float ``[T, 21, 3]``.
        mano: MANO parameters (``betas``, ``hand_pose``, ``global_orient``, ``transl``), ``[T, *]``.
    """

    position: np.ndarray
    rotation: np.ndarray
    curl: np.ndarray
    object_pose: np.ndarray
    vertices: torch.Tensor
    keypoints: torch.Tensor
    mano: dict[str, torch.Tensor]

    @property
    def num_frames(self) -> int:
        return int(self.position.shape[0])


def sample_episode_spec(rng: np.random.Generator) -> EpisodeSpec:
    """Draw one episode's spec from ``rng`` (deterministic for a seeded generator)."""
    verbs = list(VERBS)
    verb = verbs[int(rng.choice(len(verbs), p=np.array(list(VERBS.values())) / sum(VERBS.values())))]
    kind = list(SHAPES)[int(rng.integers(len(SHAPES)))]
    large = bool(rng.random() < 0.5)
    scale = rng.uniform(1.15, 1.45) if large else rng.uniform(0.8, 1.0)
    if kind == "box":
        size = tuple(float(s) for s in rng.uniform(0.02, 0.03, 3) * scale)
    elif kind == "sphere":
        size = (float(rng.uniform(0.024, 0.03) * scale),)
    elif kind == "cylinder":
        size = (float(rng.uniform(0.02, 0.026) * scale), float(rng.uniform(0.025, 0.04) * scale))
    else:
        size = (float(rng.uniform(0.018, 0.024) * scale), float(rng.uniform(0.012, 0.02) * scale))
    colour = list(COLOURS)[int(rng.integers(len(COLOURS)))]
    x_lo, x_hi = (-0.02, 0.14) if verb == "move left" else (-0.14, 0.02) if verb == "move right" else (-0.1, 0.1)
    y_hi = 0.02 if verb == "place" else 0.0 if verb == "push" else 0.08
    xy = (float(rng.uniform(x_lo, x_hi)), float(rng.uniform(-0.08, y_hi)))
    tint = rng.uniform(0.75, 1.0, 3)
    amount = {"lift": (0.1, 0.16), "move left": (0.12, 0.18), "move right": (0.12, 0.18),
              "place": (0.14, 0.2), "push": (0.08, 0.14), "grasp": (0.06, 0.09)}[verb]  # fmt: skip
    return EpisodeSpec(
        verb=verb,
        shape=Primitive(kind, size),
        size_word="large" if large else "small",
        colour=colour,
        object_xy=xy,
        object_yaw=float(rng.uniform(-np.pi, np.pi)) if kind == "box" else 0.0,
        table_rgba=(float(tint[0]), float(tint[1]), float(tint[2]), 1.0),
        start_position=(
            float(rng.uniform(0.06, 0.2)), float(rng.uniform(-0.3, -0.2)), float(rng.uniform(0.1, 0.18))
        ),
        start_yaw=float(rng.uniform(-0.4, 0.2)),
        start_curl=float(rng.uniform(0.15, 0.4)),
        approach_yaw=float(rng.uniform(-0.25, 0.25)),
        amount=float(rng.uniform(*amount)),
        reach_frames=int(rng.integers(12, 17)),
    )


def instruction(spec: EpisodeSpec) -> str:
    """The episode's language instruction, naming the verb, size, colour and shape."""
    noun = f"{spec.size_word} {spec.colour} {SHAPES[spec.shape.kind]}"
    if spec.verb == "move left":
        return f"move the {noun} to the left"
    if spec.verb == "move right":
        return f"move the {noun} to the right"
    if spec.verb == "place":
        return f"place the {noun} at the back of the table"
    if spec.verb == "push":
        return f"push the {noun} forward"
    return f"{spec.verb} the {noun}"


def _object_pose(spec: EpisodeSpec) -> np.ndarray:
    pose = np.eye(4)
    c, s = np.cos(spec.object_yaw), np.sin(spec.object_yaw)
    pose[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    pose[:3, 3] = (spec.object_xy[0], spec.object_xy[1], spec.shape.half_height)
    return pose


def _world_sd(shape: Primitive, pose: np.ndarray, vertices: torch.Tensor) -> torch.Tensor:
    """Signed distance ``[N, V]`` of vertices ``[N, V, 3]`` to the object at ``pose``."""
    rot = torch.as_tensor(pose[:3, :3], dtype=vertices.dtype)
    local = (vertices - torch.as_tensor(pose[:3, 3], dtype=vertices.dtype)) @ rot  # [N, V, 3]
    return shape.signed_distance(local)


def _first_clear(
    rig: HandRig, spec: EpisodeSpec, pose: np.ndarray, rotation: np.ndarray, start: np.ndarray,
    curl: np.ndarray, *, along: np.ndarray, span: float, check_object: bool = True,
) -> np.ndarray:
    """The first wrist position ``start + s * along`` (``s`` from 0 to ``span``) at which the hand
    touches neither the table nor (if ``check_object``) the object."""
    s = np.linspace(0.0, span, 48)
    pos = start[None] + s[:, None] * along[None]  # [48, 3]
    # a rigid shift of the wrist moves every vertex by the same offset: pose once, then shift
    verts0, _, _ = rig.pose(start[None], rotation[None], curl[None])  # [1, 778, 3]
    verts = verts0 + torch.as_tensor(pos - start, dtype=verts0.dtype)[:, None]  # [48, 778, 3]
    clear = verts[..., 2].amin(dim=1) > 0.004  # [48]
    if check_object:
        clear &= _world_sd(spec.shape, pose, verts).amin(dim=1) > 0.004
    clear_np = clear.numpy()
    return pos[int(np.argmax(clear_np))] if clear_np.any() else pos[-1]


def _close_fingers(rig: HandRig, spec, pose, position, rotation) -> np.ndarray:
    """Per-finger curls ``[5]``: curl until touching the object (+ squeeze) or the table."""
    levels = np.linspace(_OPEN_CURL, 1.0, 20)
    n = len(levels)
    curl = np.repeat(levels[:, None], 5, 1)  # [20, 5]
    verts, _, _ = rig.pose(np.repeat(position[None], n, 0), np.repeat(rotation[None], n, 0), curl)
    sd = _world_sd(spec.shape, pose, verts).numpy()  # [20, 778]
    z = verts[..., 2].numpy()
    out = np.zeros(5)
    for f in range(5):
        mask = rig.finger_vertices[f]
        touch = sd[:, mask].min(axis=1) < _TOUCH
        blocked = z[:, mask].min(axis=1) < 0.002
        limit = levels[max(int(np.argmax(blocked)) - 1, 0)] if blocked.any() else 1.0
        if touch.any() and (not blocked.any() or np.argmax(touch) < np.argmax(blocked)):
            out[f] = min(levels[int(np.argmax(touch))] + _SQUEEZE, limit)
        else:
            out[f] = min(0.7, limit)
    return out


def script_episode(spec: EpisodeSpec, rig: HandRig) -> EpisodeMotion:
    """Script the hand and object motion of ``spec`` (see the module docstring)."""
    obj0 = _object_pose(spec)
    top = np.array([obj0[0, 3], obj0[1, 3], 2 * spec.shape.half_height])
    start_rot = orientation(
        (np.sin(spec.start_yaw), np.cos(spec.start_yaw), 0.25), (-0.3, 0.0, -1.0)
    )
    start = Keyframe(0, np.array(spec.start_position), start_rot, np.full(5, spec.start_curl))
    yaw = spec.approach_yaw
    r = spec.reach_frames
    open_curl = np.full(5, _OPEN_CURL)
    if spec.verb == "push":
        rot = orientation((0.45 * np.sin(yaw), 0.45 * np.cos(yaw), -1.0), (np.sin(yaw), np.cos(yaw), 0.45))
        curl = open_curl + 0.15
        direction = np.array([np.sin(yaw), np.cos(yaw), 0.0])
        guess = np.array([top[0], top[1], max(spec.shape.half_height, 0.03)]) - rig.palm_offset(rot)
        # rise until clear of the table, then back off (against the push) until clear of the object
        base = _first_clear(rig, spec, obj0, rot, guess - np.array([0.0, 0.0, 0.04]), curl,
                            along=np.array([0.0, 0.0, 1.0]), span=0.12, check_object=False)
        back = _first_clear(rig, spec, obj0, rot, base, curl, along=-direction, span=0.2)
        touch = back + 0.006 * direction
        d = spec.amount * direction
        keys = [
            start,
            Keyframe(r, back - 0.05 * direction + np.array([0.0, 0.0, 0.03]), rot, curl),
            Keyframe(r + 5, touch, rot, curl),
            Keyframe(r + 19, touch + d, rot, curl),
            Keyframe(r + 26, touch + d + np.array([0.0, -0.08, 0.06]), rot, open_curl),
        ]
        grab, release, follow = r + 5, r + 19, "translate"
        end = r + 29
    else:
        rot = orientation((0.98 * np.sin(yaw), 0.98 * np.cos(yaw), -0.2), (0.0, 0.0, -1.0))
        above = top - rig.palm_offset(rot, grasp=True)
        grasp_pos = _first_clear(rig, spec, obj0, rot, above + np.array([0.0, 0.0, -0.04]),
                                 open_curl, along=np.array([0.0, 0.0, 1.0]), span=0.14)
        closed = _close_fingers(rig, spec, obj0, grasp_pos, rot)
        pre = grasp_pos + np.array([0.0, 0.0, 0.06])
        c = r + 11  # fingers closed
        keys = [start, Keyframe(r, pre, rot, open_curl), Keyframe(r + 6, grasp_pos, rot, open_curl),
                Keyframe(c, grasp_pos, rot, closed)]
        up = np.array([0.0, 0.0, 1.0])
        if spec.verb == "grasp":
            keys += [Keyframe(c + 4, grasp_pos + 0.01 * up, rot, closed),
                     Keyframe(c + 8, grasp_pos, rot, closed),
                     Keyframe(c + 12, grasp_pos, rot, open_curl),
                     Keyframe(c + 20, grasp_pos + spec.amount * up, rot, open_curl)]
            release, end = c + 8, c + 22  # let go once the object is back on the table
        elif spec.verb == "lift":
            keys += [Keyframe(c + 12, grasp_pos + spec.amount * up, rot, closed),
                     Keyframe(c + 16, grasp_pos + (spec.amount + 0.01) * up, rot, closed)]
            release, end = c + 100, c + 19
        else:
            if spec.verb == "place":
                d = np.array([0.0, spec.amount, 0.0])
            else:
                d = np.array([-spec.amount if spec.verb == "move left" else spec.amount, 0.0, 0.0])
            keys += [Keyframe(c + 6, grasp_pos + 0.06 * up, rot, closed),
                     Keyframe(c + 17, grasp_pos + d + 0.06 * up, rot, closed),
                     Keyframe(c + 23, grasp_pos + d, rot, closed),
                     Keyframe(c + 27, grasp_pos + d, rot, open_curl),
                     Keyframe(c + 33, grasp_pos + d + 0.09 * up, rot, open_curl)]
            release, end = c + 23, c + 35  # let go once the object is back on the table
        grab, follow = c - 1, "rigid"
    num_frames = end
    position, rotation, curl_t = interpolate_keyframes(keys, num_frames)
    verts, kps, mano = rig.pose(position, rotation, curl_t)
    object_pose = np.repeat(obj0[None], num_frames, 0)
    hand = np.repeat(np.eye(4)[None], num_frames, 0)  # world-from-hand per frame
    hand[:, :3, :3], hand[:, :3, 3] = rotation, position
    for t in range(grab, min(release, num_frames - 1) + 1):
        if follow == "rigid":
            object_pose[t] = hand[t] @ np.linalg.inv(hand[grab]) @ obj0
        else:
            object_pose[t, :3, 3] = obj0[:3, 3] + (position[t] - position[grab]) * np.array([1, 1, 0])
    object_pose[min(release, num_frames - 1) + 1 :] = object_pose[min(release, num_frames - 1)]
    return EpisodeMotion(position, rotation, curl_t, object_pose, verts, kps, mano)
