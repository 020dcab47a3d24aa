"""The slot table against the paper's Table "Semantic organization of the 200-dim action space"."""

import pytest

from ttp_rl.keys import ACTION_DIM
from ttp_rl.spaces.action import ACTION_SLOTS, STATE_ONLY_SLOTS, reserved_dims, slot

# (name, first, last) copied from the paper's table (inclusive ranges).
PAPER_SLOTS = [
    ("eef_position", 0, 2),
    ("eef_rotation", 3, 5),
    ("left_eef_position", 9, 11),
    ("left_eef_rotation", 12, 14),
    ("gripper_position", 18, 18),
    ("left_gripper_position", 19, 19),
    ("dexhand_position", 20, 25),
    ("left_dexhand_position", 32, 37),
    ("libero_gripper_position", 44, 45),
    ("arm_joint_position", 50, 56),
    ("left_arm_joint_position", 57, 63),
    ("head_position", 64, 65),
    ("waist_position", 66, 68),
    ("base_position", 70, 72),
    ("base_motion", 73, 73),
    ("control_mode", 74, 74),
    ("right_beta", 90, 99),
    ("left_beta", 100, 109),
    ("right_theta", 110, 154),
    ("left_theta", 155, 199),
]
# The paper's "Reserved" rows (inclusive).
PAPER_RESERVED = [(6, 8), (15, 17), (26, 31), (38, 43), (46, 49), (69, 69), (75, 75), (76, 89)]


def test_slot_table_matches_paper():
    assert len(PAPER_SLOTS) == 20
    assert ACTION_DIM == 200
    assert list(ACTION_SLOTS) == [name for name, _, _ in PAPER_SLOTS]
    for name, first, last in PAPER_SLOTS:
        assert slot(name) == slice(first, last + 1), name


def test_slots_and_reserved_tile_the_200_dims():
    named = [i for s in ACTION_SLOTS.values() for i in range(s.start, s.stop)]
    assert len(named) == len(set(named)), "slots overlap"
    reserved = [i for a, b in PAPER_RESERVED for i in range(a, b + 1)]
    assert reserved_dims() == reserved
    assert sorted(named + reserved) == list(range(ACTION_DIM))


def test_state_only_slots_are_the_betas():
    assert STATE_ONLY_SLOTS == {"right_beta", "left_beta"}


def test_unknown_slot_lists_known_ones():
    with pytest.raises(KeyError, match=r"unknown action slot 'elbow'.*eef_position.*left_theta"):
        slot("elbow")
