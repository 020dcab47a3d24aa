"""The MANO interface: the arrays a hand model is built from, and their checks.

Both the user's licensed MANO files (:func:`ttp_rl.hand.load_mano_file`) and ttp_rl's
redistributable stand-in hand (:func:`ttp_rl.hand.load_standin_hand`) produce a
:class:`HandParams` with exactly these shapes, so everything downstream (LBS, the tactile
layout, retargeting) is written once against this interface.

MANO joint order (16 joints; ``parents`` is row 0 of MANO's ``kintree_table``)::

    0 wrist
    1 index1 (MCP)   2 index2 (PIP)   3 index3 (DIP)
    4 middle1        5 middle2        6 middle3
    7 little1        8 little2        9 little3
    10 ring1         11 ring2         12 ring3
    13 thumb1 (CMC)  14 thumb2 (MCP)  15 thumb3 (IP)

The 21 keypoints are these 16 joints followed by the 5 fingertip vertices
``tip_vertex_ids`` in the order thumb, index, middle, ring, little (:data:`KEYPOINT_NAMES`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor

__all__ = [
    "HandParams",
    "JOINT_NAMES",
    "KEYPOINT_NAMES",
    "TIP_NAMES",
    "FINGER_JOINTS",
    "NUM_VERTICES",
    "NUM_FACES",
    "NUM_JOINTS",
    "NUM_KEYPOINTS",
    "NUM_BETAS",
    "NUM_POSE",
    "MANO_PARENTS",
]

NUM_VERTICES: int = 778
NUM_FACES: int = 1538
NUM_JOINTS: int = 16
NUM_KEYPOINTS: int = 21
NUM_BETAS: int = 10
#: axis-angle dims of the 15 non-root joints
NUM_POSE: int = 45

#: MANO's 16 joints, in MANO's order.
JOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "index1", "index2", "index3",
    "middle1", "middle2", "middle3",
    "little1", "little2", "little3",
    "ring1", "ring2", "ring3",
    "thumb1", "thumb2", "thumb3",
)  # fmt: skip
#: The fingertip keypoints, in the order of ``HandParams.tip_vertex_ids``.
TIP_NAMES: tuple[str, ...] = ("thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip")
#: The 21 keypoints of :class:`~ttp_rl.hand.model.HandOutput`: 16 joints then 5 tips.
KEYPOINT_NAMES: tuple[str, ...] = JOINT_NAMES + TIP_NAMES
#: finger -> its (proximal, middle, distal) joint indices in MANO order.
FINGER_JOINTS: dict[str, tuple[int, int, int]] = {
    "thumb": (13, 14, 15),
    "index": (1, 2, 3),
    "middle": (4, 5, 6),
    "ring": (10, 11, 12),
    "little": (7, 8, 9),
}
#: MANO's kinematic tree (row 0 of ``kintree_table``, root marked -1).
MANO_PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)

# field -> (shape, dtype); shapes are exact
_SPEC: dict[str, tuple[tuple[int, ...], torch.dtype]] = {
    "v_template": ((NUM_VERTICES, 3), torch.float32),
    "faces": ((NUM_FACES, 3), torch.long),
    "shapedirs": ((NUM_VERTICES, 3, NUM_BETAS), torch.float32),
    "posedirs": ((NUM_VERTICES, 3, 9 * (NUM_JOINTS - 1)), torch.float32),
    "J_regressor": ((NUM_JOINTS, NUM_VERTICES), torch.float32),
    "weights": ((NUM_VERTICES, NUM_JOINTS), torch.float32),
    "parents": ((NUM_JOINTS,), torch.long),
    "hands_components": ((NUM_POSE, NUM_POSE), torch.float32),
    "hands_mean": ((NUM_POSE,), torch.float32),
    "tip_vertex_ids": ((5,), torch.long),
}


@dataclass(frozen=True)
class HandParams:
    """The arrays of a MANO-compatible hand (float32 tensors unless noted).

    Attributes:
        v_template: rest-pose mesh vertices ``[778, 3]`` (metres).
        faces: triangles ``[1538, 3]`` (long), vertex indices, counter-clockwise seen from outside.
        shapedirs: shape blend shapes ``[778, 3, 10]``; ``v += shapedirs @ betas``.
        posedirs: pose-corrective blend shapes ``[778, 3, 135]``, driven by the flattened
            ``R_i - I`` of joints 1..15.
        J_regressor: ``[16, 778]``; rest joints ``J = J_regressor @ v_shaped``.
        weights: linear-blend-skinning weights ``[778, 16]``, rows sum to 1.
        parents: ``[16]`` (long) parent of each joint, ``parents[0] == -1``, ``parents[i] < i``.
        hands_components: PCA pose basis ``[45, 45]``; row ``k`` is component ``k``
            (``pose = coeffs @ hands_components[:n]``).
        hands_mean: mean pose ``[45]`` (axis-angle of joints 1..15).
        tip_vertex_ids: ``[5]`` (long) fingertip vertices: thumb, index, middle, ring, little.
        side: ``"right"`` or ``"left"``.
        name: where the arrays come from, e.g. ``"mano"`` or ``"standin-v1"``.
    """

    v_template: Tensor
    faces: Tensor
    shapedirs: Tensor
    posedirs: Tensor
    J_regressor: Tensor
    weights: Tensor
    parents: Tensor
    hands_components: Tensor
    hands_mean: Tensor
    tip_vertex_ids: Tensor
    side: str
    name: str

    def tensors(self) -> dict[str, Tensor]:
        """The tensor fields by name (for saving or registering as buffers)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name in _SPEC}

    def validate(self, *, weight_atol: float = 1e-4) -> HandParams:
        """Check every field; raise ``ValueError`` naming the field and what was expected.

        Checks: exact shapes and dtypes, finite values, ``side`` in {"right", "left"}, skinning
        weight rows summing to 1, ``parents`` forming a tree rooted at joint 0 in topological
        order (``parents[i] < i``), faces and tip ids indexing existing vertices, and no face
        repeating a vertex.

        Keyword Args:
            weight_atol: tolerance on ``weights.sum(1) == 1``.

        Returns:
            ``self``, so ``params = HandParams(...).validate()`` reads well.
        """
        where = f"HandParams(name={self.name!r}, side={self.side!r})"
        for fname, (shape, dtype) in _SPEC.items():
            value = getattr(self, fname)
            if not isinstance(value, Tensor):
                raise ValueError(
                    f"{where}: field {fname!r} must be a torch.Tensor, got {type(value).__name__}"
                )
            if tuple(value.shape) != shape:
                raise ValueError(
                    f"{where}: field {fname!r} has shape {list(value.shape)}, expected {list(shape)}"
                )
            if value.dtype != dtype:
                raise ValueError(
                    f"{where}: field {fname!r} has dtype {value.dtype}, expected {dtype}"
                )
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                bad = torch.nonzero(~torch.isfinite(value))[0].tolist()
                raise ValueError(f"{where}: field {fname!r} has a non-finite value at index {bad}")
        if self.side not in ("right", "left"):
            raise ValueError(f"{where}: side must be 'right' or 'left', got {self.side!r}")
        row_sums = self.weights.sum(1)
        bad_rows = torch.nonzero((row_sums - 1).abs() > weight_atol).flatten()
        if bad_rows.numel():
            v = int(bad_rows[0])
            raise ValueError(
                f"{where}: field 'weights' row {v} sums to {float(row_sums[v])!r}, expected 1 "
                f"({bad_rows.numel()} bad rows)"
            )
        if bool((self.weights < -weight_atol).any()):
            raise ValueError(f"{where}: field 'weights' has negative entries")
        parents = self.parents.tolist()
        if parents[0] != -1:
            raise ValueError(f"{where}: field 'parents'[0] is {parents[0]}, expected -1 (root)")
        for i, p in enumerate(parents[1:], start=1):
            if not 0 <= p < i:
                raise ValueError(
                    f"{where}: field 'parents'[{i}] is {p}, expected a joint index in [0, {i}) "
                    "(a tree rooted at 0, listed in topological order)"
                )
        for fname in ("faces", "tip_vertex_ids"):
            value = getattr(self, fname)
            lo, hi = int(value.min()), int(value.max())
            if lo < 0 or hi >= NUM_VERTICES:
                raise ValueError(
                    f"{where}: field {fname!r} indexes vertices in [{lo}, {hi}], expected "
                    f"[0, {NUM_VERTICES - 1}]"
                )
        degenerate = (
            (self.faces[:, 0] == self.faces[:, 1])
            | (self.faces[:, 1] == self.faces[:, 2])
            | (self.faces[:, 0] == self.faces[:, 2])
        )
        if bool(degenerate.any()):
            f = int(torch.nonzero(degenerate)[0])
            raise ValueError(
                f"{where}: field 'faces' row {f} repeats a vertex: {self.faces[f].tolist()}"
            )
        return self
