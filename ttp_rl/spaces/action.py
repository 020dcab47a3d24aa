"""The unified 200-dim state/action space: ONE slot table.

Exactly the paper's Table "Semantic organization of the 200-dimensional action space" (itself
Being-H0.5's layout). Reserved ranges (6-8, 15-17, 26-31, 38-43, 46-49, 69, 75, 76-89) have no
name and are never used by an embodiment. The same slots serve the state ``s_t`` and the action
``a_t``; ``right_beta`` / ``left_beta`` (MANO shape) are state-only.
"""

from __future__ import annotations

from ttp_rl.keys import ACTION_DIM

__all__ = ["ACTION_DIM", "ACTION_SLOTS", "STATE_ONLY_SLOTS", "slot", "reserved_dims"]

#: name -> slice into the 200 dims (half-open, so ``eef_position`` 0-2 is ``slice(0, 3)``).
ACTION_SLOTS: dict[str, slice] = {
    "eef_position": slice(0, 3),
    "eef_rotation": slice(3, 6),
    "left_eef_position": slice(9, 12),
    "left_eef_rotation": slice(12, 15),
    "gripper_position": slice(18, 19),
    "left_gripper_position": slice(19, 20),
    "dexhand_position": slice(20, 26),
    "left_dexhand_position": slice(32, 38),
    "libero_gripper_position": slice(44, 46),
    "arm_joint_position": slice(50, 57),
    "left_arm_joint_position": slice(57, 64),
    "head_position": slice(64, 66),
    "waist_position": slice(66, 69),
    "base_position": slice(70, 73),
    "base_motion": slice(73, 74),
    "control_mode": slice(74, 75),
    "right_beta": slice(90, 100),
    "left_beta": slice(100, 110),
    "right_theta": slice(110, 155),
    "left_theta": slice(155, 200),
}

#: Slots the paper marks "only for state".
STATE_ONLY_SLOTS: frozenset[str] = frozenset({"right_beta", "left_beta"})


def slot(name: str) -> slice:
    """The slice of slot ``name``; an unknown name raises ``KeyError`` listing the known ones."""
    try:
        return ACTION_SLOTS[name]
    except KeyError:
        raise KeyError(
            f"unknown action slot {name!r}; known slots: {', '.join(ACTION_SLOTS)}"
        ) from None


def reserved_dims() -> list[int]:
    """The dims no slot names (the paper's "Reserved" rows)."""
    used = {i for s in ACTION_SLOTS.values() for i in range(s.start, s.stop)}
    return [i for i in range(ACTION_DIM) if i not in used]
