"""Embodiment adapters: native <-> unified round trips, masks, registry, errors."""

import math

import hypothesis.strategies as st
import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis.extra.numpy import arrays

from ttp_rl.keys import ACTION_DIM, HAND_NAMES
from ttp_rl.spaces import (
    EMBODIMENTS,
    Embodiment,
    FieldMap,
    embodiment_id,
    embodiment_name,
    get_embodiment,
    mask_table,
    register_embodiment,
    slot,
)

# Which unified dims each built-in fills: slot names (whole slot) or (slot, first, stop) sub-ranges
# relative to the slot's start. Written out by hand from the paper's platforms.
EXPECTED_DIMS = {
    "human_mano": [
        "eef_position", "eef_rotation", "right_beta", "right_theta",
        "left_eef_position", "left_eef_rotation", "left_beta", "left_theta",
    ],
    "franka_inspire": ["arm_joint_position", "eef_position", "eef_rotation", "dexhand_position"],
    "realman_dual_inspire": [
        ("arm_joint_position", 0, 6), "eef_position", "eef_rotation", "dexhand_position",
        ("left_arm_joint_position", 0, 6), "left_eef_position", "left_eef_rotation",
        "left_dexhand_position",
    ],
    "franka_gripper": ["arm_joint_position", "eef_position", "eef_rotation", "gripper_position"],
    "franka_dexbotic": [
        "arm_joint_position", "eef_position", "eef_rotation", "dexhand_position",
        ("dexhand_position", 6, 12),  # the paper's "Right hand extension", dims 26-31
    ],
    "libero": ["eef_position", "eef_rotation", "libero_gripper_position"],
}  # fmt: skip
EXPECTED_NATIVE_DIM = {
    "human_mano": 122, "franka_inspire": 19, "realman_dual_inspire": 36,
    "franka_gripper": 14, "franka_dexbotic": 25, "libero": 8,
}  # fmt: skip
BUILTIN_ORDER = list(EXPECTED_DIMS)


def _expected_index(name: str) -> list[int]:
    out = []
    for entry in EXPECTED_DIMS[name]:
        if isinstance(entry, str):
            s = slot(entry)
            out += range(s.start, s.stop)
        else:
            s = slot(entry[0])
            out += range(s.start + entry[1], s.start + entry[2])
    return out


@pytest.fixture
def scratch_registry():
    """Restore the global registry after a test that registers embodiments."""
    saved = dict(EMBODIMENTS)
    yield
    EMBODIMENTS.clear()
    EMBODIMENTS.update(saved)


@st.composite
def native_batches(draw):
    name = draw(st.sampled_from(sorted(EMBODIMENTS)))
    emb = EMBODIMENTS[name]
    batch = draw(st.lists(st.integers(0, 3), max_size=3))
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    values = draw(
        arrays(
            dtype,
            (*batch, emb.native_dim),
            elements=st.floats(-1e6, 1e6, allow_nan=False, width=32),
        )
    )
    return emb, torch.from_numpy(values)


@given(native_batches())
def test_round_trip_exact_and_unused_dims_zero(case):
    emb, native = case
    unified = emb.to_unified(native)
    assert unified.shape == (*native.shape[:-1], ACTION_DIM)
    assert unified.dtype == native.dtype
    assert torch.equal(
        unified[..., ~emb.state_mask()], torch.zeros_like(unified[..., ~emb.state_mask()])
    )
    assert torch.equal(emb.from_unified(unified), native)


@given(native_batches())
def test_unified_to_native_to_unified(case):
    emb, native = case
    unified = emb.to_unified(native)
    assert torch.equal(emb.to_unified(emb.from_unified(unified)), unified)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_low_precision_dtype_preserved(dtype):
    emb = get_embodiment("franka_inspire")
    native = torch.randn(3, emb.native_dim).to(dtype)
    unified = emb.to_unified(native)
    assert unified.dtype == dtype
    assert torch.equal(emb.from_unified(unified), native)


def test_gradient_flows_through_adapter():
    emb = get_embodiment("human_mano")
    native = torch.randn(2, emb.native_dim, requires_grad=True)
    emb.to_unified(native).sum().backward()
    assert torch.equal(native.grad, torch.ones_like(native))


def test_builtins_ids_and_layouts():
    assert list(EMBODIMENTS)[: len(BUILTIN_ORDER)] == BUILTIN_ORDER
    for i, name in enumerate(BUILTIN_ORDER):
        emb = get_embodiment(name)
        assert embodiment_id(name) == i
        assert embodiment_name(i) == name
        assert emb.native_dim == EXPECTED_NATIVE_DIM[name]
        assert len(emb.native_names) == emb.native_dim == len(set(emb.native_names))
        assert emb.unified_index().tolist() == _expected_index(name)


@pytest.mark.parametrize("name", BUILTIN_ORDER)
def test_masks_match_the_slots_used(name):
    emb = get_embodiment(name)
    expected = torch.zeros(ACTION_DIM, dtype=torch.bool)
    expected[_expected_index(name)] = True
    assert torch.equal(emb.state_mask(), expected)
    action = expected.clone()
    action[slot("right_beta")] = False
    action[slot("left_beta")] = False
    assert torch.equal(emb.action_mask(), action)


def test_action_mask_excludes_beta_only_for_mano():
    emb = get_embodiment("human_mano")
    diff = (emb.state_mask() & ~emb.action_mask()).nonzero().flatten().tolist()
    assert diff == list(range(90, 110))
    for name in BUILTIN_ORDER[1:]:
        e = get_embodiment(name)
        assert torch.equal(e.state_mask(), e.action_mask())


def test_mano_native_layout():
    emb = get_embodiment("human_mano")
    assert emb.field_slice("right_transl") == slice(0, 3)
    assert emb.field_slice("right_global_orient") == slice(3, 6)
    assert emb.field_slice("right_beta") == slice(6, 16)
    assert emb.field_slice("right_theta") == slice(16, 61)
    assert emb.field_slice("left_transl") == slice(61, 64)
    assert emb.field_slice("left_theta") == slice(77, 122)
    native = torch.zeros(emb.native_dim)
    native[emb.field_slice("left_beta")] = torch.arange(1.0, 11.0)
    assert torch.equal(emb.to_unified(native)[slot("left_beta")], torch.arange(1.0, 11.0))
    assert emb.native_names[16] == "right_index1_rx"


def test_dexbotic_uses_the_hand_extension():
    emb = get_embodiment("franka_dexbotic")
    native = torch.zeros(emb.native_dim)
    native[emb.field_slice("dexbotic_extension")] = 1.0
    assert emb.to_unified(native).nonzero().flatten().tolist() == list(range(26, 32))


def test_hands_and_tactile():
    assert HAND_NAMES == ("left", "right")
    assert get_embodiment("human_mano").tactile_available().tolist() == [True, True]
    assert get_embodiment("franka_gripper").tactile_available().tolist() == [False, True]
    assert get_embodiment("libero").tactile_available().tolist() == [False, False]
    sensors = {n: get_embodiment(n).tactile_sensor for n in BUILTIN_ORDER}
    assert sensors == {
        "human_mano": "mano_surface", "franka_inspire": "inspire_piezo",
        "realman_dual_inspire": "inspire_piezo", "franka_gripper": "gripper_gel_pad",
        "franka_dexbotic": "fingertip_3axis", "libero": "none",
    }  # fmt: skip
    assert get_embodiment("realman_dual_inspire").num_hands == 2


def test_mask_table_rows():
    ids = torch.tensor([[0, 3], [5, 1]])
    table = mask_table("action")
    assert table.shape == (len(EMBODIMENTS), ACTION_DIM)
    assert torch.equal(table[ids][1, 0], get_embodiment("libero").action_mask())
    assert torch.equal(mask_table("state")[0], get_embodiment("human_mano").state_mask())
    with pytest.raises(ValueError, match="'state' or 'action', got 'both'"):
        mask_table("both")


# -- errors ------------------------------------------------------------------------------------
def test_from_unified_strict_names_stray_dims():
    emb = get_embodiment("libero")
    unified = emb.to_unified(torch.ones(2, 8))
    unified[1, 7] = 0.5
    unified[0, 120] = -2.0
    with pytest.raises(
        ValueError, match=r"'libero'.*non-zero values on dims \[7, 120\].*strict=False"
    ):
        emb.from_unified(unified)
    assert torch.equal(emb.from_unified(unified, strict=False), torch.ones(2, 8))


def test_wrong_trailing_dim():
    emb = get_embodiment("franka_gripper")
    with pytest.raises(ValueError, match=r"'franka_gripper'.*shape \[\*B, 14\], got \[3, 13\]"):
        emb.to_unified(torch.zeros(3, 13))
    with pytest.raises(ValueError, match=r"shape \[\*B, 200\], got \[199\]"):
        emb.from_unified(torch.zeros(199))


def test_non_float_dtype():
    emb = get_embodiment("libero")
    with pytest.raises(ValueError, match=r"'libero'.*float tensor, got dtype torch.int64"):
        emb.to_unified(torch.zeros(2, 8, dtype=torch.long))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_names_index_and_value(bad):
    emb = get_embodiment("franka_inspire")
    native = torch.zeros(2, 3, emb.native_dim)
    native[1, 2, 4] = bad
    with pytest.raises(
        ValueError, match=rf"'franka_inspire'.*{bad!r}.*\(1, 2, 4\) \(panda_joint5\)"
    ):
        emb.to_unified(native)
    unified = torch.zeros(ACTION_DIM)
    unified[51] = bad
    with pytest.raises(ValueError, match=r"index \(51,\) \(unified dim 51\)"):
        emb.from_unified(unified)


def test_unknown_embodiment_lists_known():
    with pytest.raises(
        KeyError, match=r"unknown embodiment 'ur5'.*human_mano.*franka_dexbotic.*libero"
    ):
        get_embodiment("ur5")
    with pytest.raises(KeyError, match=r"unknown embodiment 'ur5'"):
        embodiment_id("ur5")
    with pytest.raises(KeyError, match=r"unknown embodiment id 99.*0=human_mano.*5=libero"):
        embodiment_name(99)


def _toy(name="toy_arm", **kw):
    fields = kw.pop("fields", (FieldMap("pos", "eef_position", ("x", "y", "z")),))
    kw.setdefault("tactile_sensor", "none")
    return Embodiment(
        name=name, native_dim=sum(f.size for f in fields), fields=fields, hands=("right",),
        tactile_hands=(), **kw,
    )  # fmt: skip


def test_register_new_embodiment_gets_next_id(scratch_registry):
    next_id = len(EMBODIMENTS)
    emb = register_embodiment(_toy(fields=[FieldMap("pos", "eef_position", ("x", "y", "z"))]))
    assert isinstance(emb.fields, tuple)
    assert embodiment_id("toy_arm") == next_id
    assert embodiment_name(next_id) == "toy_arm"
    assert get_embodiment("toy_arm") is emb
    with pytest.raises(ValueError, match=rf"'toy_arm' is already registered \(id {next_id}\)"):
        register_embodiment(_toy())
    assert "toy_arm" in EMBODIMENTS


def test_invalid_layouts():
    with pytest.raises(KeyError, match=r"unknown action slot 'elbow'"):
        _toy(fields=(FieldMap("e", "elbow", ("a",)),))
    with pytest.raises(
        ValueError, match=r"field 'big'.*does not fit slot 'eef_position' \(3 dims\)"
    ):
        _toy(fields=(FieldMap("big", "eef_position", ("a", "b", "c", "d")),))
    with pytest.raises(ValueError, match=r"'dexhand_position' \(6 dims \+ 6 extension dims\)"):
        _toy(fields=(FieldMap("h", "dexhand_position", tuple("abcdefg"), offset=6),))
    with pytest.raises(ValueError, match=r"overlap on unified dims \[1, 2\]"):
        _toy(
            fields=(
                FieldMap("a", "eef_position", ("a", "b", "c")),
                FieldMap("b", "eef_position", ("d", "e"), offset=1),
            )
        )
    with pytest.raises(ValueError, match=r"fields sum to 3 dims, native_dim is 4"):
        Embodiment(name="x", native_dim=4, fields=(FieldMap("p", "eef_position", ("x", "y", "z")),),
                   hands=("right",), tactile_hands=(), tactile_sensor="none")  # fmt: skip
    with pytest.raises(ValueError, match=r"unknown tactile_sensor 'skin'"):
        _toy(tactile_sensor="skin")
    with pytest.raises(ValueError, match=r"hands \('middle',\)"):
        Embodiment(name="x", native_dim=1, fields=(FieldMap("g", "gripper_position", ("g",)),),
                   hands=("middle",), tactile_hands=(), tactile_sensor="none")  # fmt: skip
    with pytest.raises(KeyError, match=r"no field 'wrist'; fields: pos"):
        _toy().field_slice("wrist")
