import collections

import pytest

from ttp_rl.hand import REGION_NAMES, region_masks, vertex_regions
from ttp_rl.hand.regions import FINGER_NAMES


def test_region_names_are_stable():
    assert REGION_NAMES[:5] == (
        "palm",
        "thumb_proximal",
        "thumb_middle",
        "thumb_distal",
        "thumb_tip",
    )
    assert len(REGION_NAMES) == 21 and len(set(REGION_NAMES)) == 21
    assert REGION_NAMES[-1] == "little_tip"


def test_every_vertex_has_a_known_region(right_params):
    regions = vertex_regions(right_params)
    assert len(regions) == 778 and set(regions) == set(REGION_NAMES)  # all 21 used
    counts = collections.Counter(regions)
    assert counts["palm"] > 150
    for finger, tip in zip(FINGER_NAMES, right_params.tip_vertex_ids.tolist()):
        assert regions[tip] == f"{finger}_tip"
        assert 5 <= counts[f"{finger}_tip"] <= 60
    wrist = right_params.v_template[:, 0] < 0.01
    assert {regions[i] for i in wrist.nonzero().flatten().tolist()} == {"palm"}


def test_tip_zone_follows_the_fraction(right_params):
    wide = collections.Counter(vertex_regions(right_params, tip_fraction=0.2))
    narrow = collections.Counter(vertex_regions(right_params, tip_fraction=0.8))
    assert wide["index_tip"] > narrow["index_tip"]
    with pytest.raises(ValueError, match=r"tip_fraction must be in \(0, 1\), got 1.5"):
        vertex_regions(right_params, tip_fraction=1.5)


def test_left_and_right_share_labels_and_masks_partition(right_params, left_params):
    assert vertex_regions(left_params) == vertex_regions(right_params)
    masks = region_masks(right_params)
    assert list(masks) == list(REGION_NAMES)
    total = sum(m.long() for m in masks.values())
    assert (total == 1).all()
