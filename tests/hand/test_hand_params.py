import dataclasses

import pytest
import torch

from ttp_rl.hand.params import (
    FINGER_JOINTS,
    JOINT_NAMES,
    KEYPOINT_NAMES,
    MANO_PARENTS,
    HandParams,
)


def test_names_and_tree_constants():
    assert len(JOINT_NAMES) == 16 and len(KEYPOINT_NAMES) == 21
    assert JOINT_NAMES[0] == "wrist" and JOINT_NAMES[13] == "thumb1"
    assert KEYPOINT_NAMES[16:] == ("thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip")
    for finger, (a, b, c) in FINGER_JOINTS.items():
        assert MANO_PARENTS[a] == 0 and MANO_PARENTS[b] == a and MANO_PARENTS[c] == b
        assert JOINT_NAMES[a].startswith(finger)


def test_standin_passes_the_interface_checks(right_params, left_params):
    for p in (right_params, left_params):
        assert p.validate() is p
        assert p.parents.tolist() == list(MANO_PARENTS)
        for name, t in p.tensors().items():
            assert t.dtype in (torch.float32, torch.long), name


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        (
            "v_template",
            torch.zeros(777, 3),
            r"'v_template' has shape \[777, 3\], expected \[778, 3\]",
        ),
        (
            "shapedirs",
            torch.zeros(778, 3, 9),
            r"'shapedirs' has shape \[778, 3, 9\], expected \[778, 3, 10\]",
        ),
        (
            "faces",
            torch.zeros(1538, 3, dtype=torch.int32),
            r"'faces' has dtype torch.int32, expected torch.int64",
        ),
        ("J_regressor", "not a tensor", r"'J_regressor' must be a torch.Tensor, got str"),
    ],
)
def test_wrong_field_raises(right_params, field, value, message):
    bad = dataclasses.replace(right_params, **{field: value})
    with pytest.raises(ValueError, match=message):
        bad.validate()


def test_non_finite_and_semantic_errors(right_params):
    v = right_params.v_template.clone()
    v[5, 1] = float("nan")
    with pytest.raises(ValueError, match=r"'v_template' has a non-finite value at index \[5, 1\]"):
        dataclasses.replace(right_params, v_template=v).validate()
    w = right_params.weights.clone()
    w[7] *= 2
    with pytest.raises(ValueError, match=r"'weights' row 7 sums to 2.0.*expected 1"):
        dataclasses.replace(right_params, weights=w).validate()
    parents = right_params.parents.clone()
    parents[4] = 5
    with pytest.raises(
        ValueError, match=r"'parents'\[4\] is 5, expected a joint index in \[0, 4\)"
    ):
        dataclasses.replace(right_params, parents=parents).validate()
    parents = right_params.parents.clone()
    parents[0] = 0
    with pytest.raises(ValueError, match=r"'parents'\[0\] is 0, expected -1"):
        dataclasses.replace(right_params, parents=parents).validate()
    faces = right_params.faces.clone()
    faces[3, 0] = 778
    with pytest.raises(
        ValueError, match=r"'faces' indexes vertices in \[0, 778\], expected \[0, 777\]"
    ):
        dataclasses.replace(right_params, faces=faces).validate()
    faces = right_params.faces.clone()
    faces[9, 1] = faces[9, 0]
    with pytest.raises(ValueError, match=r"'faces' row 9 repeats a vertex"):
        dataclasses.replace(right_params, faces=faces).validate()
    with pytest.raises(ValueError, match=r"side must be 'right' or 'left', got 'up'"):
        dataclasses.replace(right_params, side="up").validate()


def test_params_are_frozen(right_params):
    with pytest.raises(dataclasses.FrozenInstanceError):
        right_params.side = "left"
    assert isinstance(right_params, HandParams)
