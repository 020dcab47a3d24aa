"""Anatomical region of every hand vertex (the tactile layout is built on these names).

A vertex's region is the segment of its dominant skinning joint: joint 0 is ``"palm"``; the
three joints of each finger give ``"<finger>_proximal"``, ``"<finger>_middle"`` and
``"<finger>_distal"`` (for the thumb: metacarpal/CMC, proximal/MCP and distal/IP segments).
The far part of each distal segment is ``"<finger>_tip"``: vertices whose projection on the
axis from the distal joint to the fingertip vertex lies beyond ``tip_fraction`` of it.

Works for any :class:`~ttp_rl.hand.params.HandParams` (MANO files or the stand-in).
"""

from __future__ import annotations

import torch

from ttp_rl.hand.params import FINGER_JOINTS, HandParams

__all__ = ["REGION_NAMES", "FINGER_NAMES", "SEGMENT_NAMES", "vertex_regions", "region_masks"]

#: fingers in keypoint order (matches ``HandParams.tip_vertex_ids``).
FINGER_NAMES: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
SEGMENT_NAMES: tuple[str, ...] = ("proximal", "middle", "distal", "tip")
#: The 21 stable region names: ``"palm"``, then per finger (thumb, index, middle, ring, little)
#: its proximal, middle, distal and tip zones.
REGION_NAMES: tuple[str, ...] = ("palm",) + tuple(
    f"{finger}_{segment}" for finger in FINGER_NAMES for segment in SEGMENT_NAMES
)


def vertex_regions(params: HandParams, *, tip_fraction: float = 0.5) -> list[str]:
    """Region name (one of :data:`REGION_NAMES`) of each of the 778 vertices.

    Args:
        params: the hand (its rest template, skinning weights, regressor and tip ids are used).

    Keyword Args:
        tip_fraction: in (0, 1): where, along the distal-joint-to-fingertip axis, the tip zone
            starts.

    Returns:
        ``list[str]`` of length 778.

    >>> from ttp_rl.hand import load_standin_hand
    >>> regions = vertex_regions(load_standin_hand())
    >>> regions[int(load_standin_hand().tip_vertex_ids[1])]
    'index_tip'
    """
    if not 0.0 < tip_fraction < 1.0:
        raise ValueError(f"vertex_regions: tip_fraction must be in (0, 1), got {tip_fraction!r}")
    v = params.v_template.double()
    joints = params.J_regressor.double() @ v  # [16, 3]
    dominant = params.weights.argmax(1).tolist()
    names = ["palm"] * v.shape[0]
    segment_of: dict[int, tuple[str, int]] = {
        j: (finger, k) for finger, js in FINGER_JOINTS.items() for k, j in enumerate(js)
    }
    for f_idx, finger in enumerate(FINGER_NAMES):
        distal = FINGER_JOINTS[finger][2]
        tip = v[int(params.tip_vertex_ids[f_idx])]
        axis = tip - joints[distal]
        t = (v - joints[distal]) @ axis / (axis @ axis)  # [778], 0 at the joint, 1 at the tip
        for i, j in enumerate(dominant):
            if segment_of.get(j, (None,))[0] != finger:
                continue
            k = segment_of[j][1]
            names[i] = f"{finger}_{'tip' if k == 2 and t[i] >= tip_fraction else SEGMENT_NAMES[k]}"
    for f_idx, finger in enumerate(FINGER_NAMES):  # the tip vertex itself is always tip zone
        names[int(params.tip_vertex_ids[f_idx])] = f"{finger}_tip"
    return names


def region_masks(params: HandParams, *, tip_fraction: float = 0.5) -> dict[str, torch.Tensor]:
    """``{region: bool [778]}`` for every name in :data:`REGION_NAMES` (possibly all False)."""
    regions = vertex_regions(params, tip_fraction=tip_fraction)
    return {
        name: torch.tensor([r == name for r in regions], dtype=torch.bool) for name in REGION_NAMES
    }
