"""Scripted hand motion for the synthetic generator: a hand rig, keyframes, min-jerk motion.

:class:`HandRig` derives, numerically from any MANO-interface hand model's flat rest pose, the
few things a motion script needs: the wrist, a canonical hand frame (``forward`` along the middle
finger, ``normal`` out of the palm, ``side = normal x forward``), a flexion axis per finger joint
(rotating by a positive angle curls the bone towards the palm), the palm centre, and which
vertices belong to which finger. A pose is then written as ``(wrist position [3], hand-frame
orientation [3, 3], curl [5], opposition)`` with ``curl`` in [0, 1] per finger (thumb, index,
middle, ring, little) and ``opposition`` in [0, 1] the thumb's swing across the palm, and
:meth:`HandRig.mano_params` turns it into MANO parameters for the model.

**Thumb opposition.** Curling alone flexes the thumb beside the palm, so it never meets the
fingers. ``opposition = 1`` adds to the thumb's CMC joint the rotation
:data:`OPPOSITION_ROTVEC` (axis-angle in the hand frame: ``0.5 (normal - forward)`` for the right
hand, mirrored for the left), found by a grid search over CMC rotations on the stand-in hand: it
brings the thumb tip within 2 cm of the index and middle fingertips at curl 0.5, 6 cm in front of
the palm, the opposed pinch a person makes; the thumb's curl then closes it further.

Keyframes are interpolated with the minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5``
(positions and curls linearly in that profile, orientations by slerp), the usual model of human
reaching, so the motion is smooth and predictable from the current state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

__all__ = [
    "FINGER_ORDER",
    "CURL_ANGLES",
    "OPPOSITION_ROTVEC",
    "HandRig",
    "Keyframe",
    "min_jerk",
    "interpolate_keyframes",
    "orientation",
]

#: Finger order of every ``curl [5]`` vector.
FINGER_ORDER: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
# MANO joint indices per finger (proximal, middle, distal), see ttp_rl.hand.params
_FINGER_JOINTS: dict[str, tuple[int, int, int]] = {
    "thumb": (13, 14, 15),
    "index": (1, 2, 3),
    "middle": (4, 5, 6),
    "ring": (10, 11, 12),
    "little": (7, 8, 9),
}
#: Flexion (radians) of each finger's three joints at ``curl = 1``.
CURL_ANGLES: dict[str, tuple[float, float, float]] = {
    "thumb": (0.45, 0.75, 0.9),
    "index": (1.35, 1.6, 1.0),
    "middle": (1.35, 1.6, 1.0),
    "ring": (1.35, 1.6, 1.0),
    "little": (1.35, 1.6, 1.0),
}
#: the thumb CMC rotation at ``opposition = 1`` (right hand; the left's is mirrored) as
#: coefficients of the hand frame's (forward, side, normal) axes: see the module docstring
OPPOSITION_ROTVEC: tuple[float, float, float] = (-0.5, 0.0, 0.5)
# fingertip keypoint (index into the model's 21 keypoints: 16 joints, then thumb..little tips)
_TIP_KEYPOINT = {"thumb": 16, "index": 17, "middle": 18, "ring": 19, "little": 20}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def orientation(forward: Sequence[float], normal: Sequence[float]) -> np.ndarray:
    """Hand-frame orientation ``[3, 3]`` (columns ``forward, side, normal``) in the world.

    ``normal`` is made orthogonal to ``forward`` (Gram-Schmidt); ``side = normal x forward``.
    """
    f = _unit(np.asarray(forward, dtype=np.float64))
    n = np.asarray(normal, dtype=np.float64)
    n = _unit(n - f * (n @ f))
    return np.stack([f, np.cross(n, f), n], axis=1)


@dataclass(frozen=True)
class Keyframe:
    """A hand pose at one frame.

    Attributes:
        frame: frame index.
        position: wrist position ``[3]`` (world, m).
        rotation: hand-frame orientation ``[3, 3]`` (see :func:`orientation`).
        curl: ``[5]`` finger curls in [0, 1], :data:`FINGER_ORDER`.
        opposition: the thumb's opposition in [0, 1] (see the module docstring).
    """

    frame: int
    position: np.ndarray
    rotation: np.ndarray
    curl: np.ndarray
    opposition: float = 0.0


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk time profile on ``s`` in [0, 1]: ``10 s^3 - 15 s^4 + 6 s^5``."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def interpolate_keyframes(
    keyframes: Sequence[Keyframe], num_frames: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample the min-jerk motion through ``keyframes`` at every frame.

    Frames before the first / after the last keyframe hold its pose.

    Returns:
        ``(position [T, 3], rotation [T, 3, 3], curl [T, 5], opposition [T])``.
    """
    frames = [k.frame for k in keyframes]
    if sorted(frames) != frames or len(set(frames)) != len(frames):
        raise ValueError(f"keyframe frames must be strictly increasing, got {frames}")
    pos = np.zeros((num_frames, 3))
    rot = np.zeros((num_frames, 3, 3))
    curl = np.zeros((num_frames, 5))
    opp = np.zeros(num_frames)
    t = np.arange(num_frames)
    first, last = keyframes[0], keyframes[-1]
    pre, post = t <= first.frame, t >= last.frame
    pos[pre], rot[pre], curl[pre], opp[pre] = (first.position, first.rotation, first.curl,
                                               first.opposition)
    pos[post], rot[post], curl[post], opp[post] = (last.position, last.rotation, last.curl,
                                                   last.opposition)
    for a, b in zip(keyframes[:-1], keyframes[1:]):
        sel = (t >= a.frame) & (t < b.frame)
        s = min_jerk((t[sel] - a.frame) / (b.frame - a.frame))  # [n]
        pos[sel] = a.position + s[:, None] * (b.position - a.position)
        curl[sel] = a.curl + s[:, None] * (b.curl - a.curl)
        opp[sel] = a.opposition + s * (b.opposition - a.opposition)
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a.rotation, b.rotation])))
        rot[sel] = slerp(s).as_matrix()
    return pos, rot, curl, opp


class HandRig:
    """Motion-script view of a MANO-interface hand model (see the module docstring).

    Args:
        model: a :class:`ttp_rl.hand.HandModel` (or any module with its forward signature and
            the ``hands_mean`` / ``flat_hand_mean`` / ``weights`` / ``tip_vertex_ids`` buffers).

    Keyword Args:
        betas: float ``[10]`` hand shape (default zeros).
    """

    def __init__(self, model: torch.nn.Module, *, betas: torch.Tensor | None = None) -> None:
        self.model = model
        self.side = str(getattr(model, "side", "right"))
        self.betas = torch.zeros(10) if betas is None else torch.as_tensor(betas).float()
        mean = model.hands_mean.float() if not model.flat_hand_mean else torch.zeros(45)
        self._pose_offset = mean.double().numpy()  # [45]: MANO param = articulation - offset
        with torch.no_grad():
            out = model(
                betas=self.betas[None], hand_pose=-torch.as_tensor(self._pose_offset)[None].float(),
                global_orient=torch.zeros(1, 3), transl=torch.zeros(1, 3),
            )  # fmt: skip
        joints = out.joints[0].double().numpy()  # [21, 3] flat rest pose
        self.rest_joints = joints
        self.rest_vertices = out.vertices[0].double().numpy()  # [778, 3]
        self.wrist_rest = joints[0]
        forward = _unit(joints[4] - joints[0])  # wrist -> middle MCP
        across = joints[1] - joints[7]  # little MCP -> index MCP (towards the thumb)
        normal = np.cross(across, forward) if self.side == "right" else np.cross(forward, across)
        self.canonical = orientation(forward, normal)  # [3, 3] model coords of the hand frame
        self.palm_centre = joints[[0, 1, 4, 7, 10]].mean(axis=0)  # model coords
        # where the object sits in the generator's top grasp: under the middle finger's PIP
        self.grasp_centre = joints[5]
        axes = np.zeros((15, 3))
        for finger, idx in _FINGER_JOINTS.items():
            chain = [*idx, _TIP_KEYPOINT[finger]]
            for j, child in zip(chain[:-1], chain[1:]):
                bone = _unit(joints[child] - joints[j])
                axes[j - 1] = _unit(np.cross(bone, self.canonical[:, 2]))
        self.flex_axes = axes  # [15, 3] unit, in each joint's (rest-aligned) frame
        mirror = 1.0 if self.side == "right" else -1.0
        self.opposition_rotvec = mirror * (self.canonical @ np.asarray(OPPOSITION_ROTVEC))  # [3]
        owner = model.weights.argmax(dim=1).numpy()  # [778] dominant joint
        self.finger_vertices = np.stack(
            [np.isin(owner, _FINGER_JOINTS[f]) for f in FINGER_ORDER]
        )  # [5, 778] bool
        self.faces = np.asarray(model.faces, dtype=np.int64)

    def articulation(self, curl: np.ndarray, opposition: np.ndarray | None = None) -> np.ndarray:
        """Axis-angle articulation of joints 1..15 ``[*B, 45]`` for curls ``[*B, 5]`` and thumb
        oppositions ``[*B]`` (default 0); the CMC's opposition and flexion compose as
        rotations (opposition first)."""
        curl = np.asarray(curl, dtype=np.float64)
        out = np.zeros((*curl.shape[:-1], 15, 3))
        for i, finger in enumerate(FINGER_ORDER):
            for j, angle in zip(_FINGER_JOINTS[finger], CURL_ANGLES[finger]):
                out[..., j - 1, :] = (curl[..., i : i + 1] * angle) * self.flex_axes[j - 1]
        if opposition is not None:
            opp = np.asarray(opposition, dtype=np.float64)[..., None] * self.opposition_rotvec
            cmc = _FINGER_JOINTS["thumb"][0] - 1
            flex = Rotation.from_rotvec(out[..., cmc, :].reshape(-1, 3))
            turned = flex * Rotation.from_rotvec(opp.reshape(-1, 3))  # [N] flex after opposition
            out[..., cmc, :] = turned.as_rotvec().reshape(out[..., cmc, :].shape)
        return out.reshape(*curl.shape[:-1], 45)

    def mano_params(
        self, position: np.ndarray, rotation: np.ndarray, curl: np.ndarray,
        opposition: np.ndarray | None = None,
    ) -> dict[str, torch.Tensor]:
        """MANO parameters (the model's forward kwargs) for poses.

        Args:
            position: wrist position ``[T, 3]`` (world).
            rotation: hand-frame orientation ``[T, 3, 3]`` (world).
            curl: ``[T, 5]``.
            opposition: ``[T]`` thumb opposition in [0, 1] (default 0).

        Returns:
            ``{"betas": [T, 10], "hand_pose": [T, 45], "global_orient": [T, 3],
            "transl": [T, 3]}`` float32.
        """
        global_rot = rotation @ self.canonical.T  # [T, 3, 3] model coords -> world
        global_orient = Rotation.from_matrix(global_rot).as_rotvec()  # [T, 3]
        transl = position - self.wrist_rest  # the root rotates about the rest wrist joint
        hand_pose = self.articulation(curl, opposition) - self._pose_offset  # [T, 45]
        t = position.shape[0]
        return {
            "betas": self.betas.expand(t, 10).clone(),
            "hand_pose": torch.as_tensor(hand_pose, dtype=torch.float32),
            "global_orient": torch.as_tensor(global_orient, dtype=torch.float32),
            "transl": torch.as_tensor(transl, dtype=torch.float32),
        }

    def pose(
        self, position: np.ndarray, rotation: np.ndarray, curl: np.ndarray,
        opposition: np.ndarray | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """Posed hands: ``(vertices [T, 778, 3], keypoints [T, 21, 3], mano params)``."""
        params = self.mano_params(position, rotation, curl, opposition)
        with torch.no_grad():
            out = self.model(**params)
        return out.vertices, out.joints, params

    def palm_offset(self, rotation: np.ndarray, *, grasp: bool = False) -> np.ndarray:
        """World offset ``[3]`` from the wrist to the palm centre (or, with ``grasp``, the grasp
        centre: the middle finger's PIP joint) for hand orientation ``[3, 3]``."""
        point = self.grasp_centre if grasp else self.palm_centre
        return rotation @ self.canonical.T @ (point - self.wrist_rest)
