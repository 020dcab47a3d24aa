"""Embodiment files: the built-ins as files (equal to the former Python builders), a robot of
your own loaded by path and registered, exact native <-> unified round trips, a cell-grid
sensor, and malformed files refused naming the file and the field."""

import json
from pathlib import Path

import pytest
import torch
import yaml

from ttp_rl.spaces.embodiment_file import (
    EmbodimentFileError,
    embodiment_from_dict,
    embodiment_to_dict,
    read_embodiment_file,
)
from ttp_rl.spaces.embodiments import (
    BUILTIN_EMBODIMENTS,
    EMBODIMENTS,
    embodiment_id,
    get_embodiment,
    load_embodiment,
)
from ttp_rl.spaces.tactile_robot import embodiment_projector
from ttp_rl.spaces.taxels import load_taxel_layout

GOLDEN = Path(__file__).parent / "assets" / "builtin_embodiments_v1.json"

UR5E_INSPIRE = {
    "format": "ttp_rl-embodiment-v1",
    "description": "UR5e + Inspire hand with a custom cell-grid skin",
    "hands": ["right"],
    "fields": [
        {"field": "arm_joints", "slot": "arm_joint_position",
         "names": ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]},
        {"field": "eef_position", "slot": "eef_position", "names": {"prefix": "eef_pos_", "count": 3}},
        {"field": "eef_rotation", "slot": "eef_rotation", "names": ["rx", "ry", "rz"]},
        {"field": "hand", "slot": "dexhand_position",
         "names": ["little", "ring", "middle", "index", "thumb_bend", "thumb_rotate"]},
    ],
    "tactile": {"sensor": "cell_grid", "hands": ["right"], "options": {
        "full_scale": 1023,
        "grids": {"index_tip": {"rows": 4, "cols": 4, "regions": ["index_tip"]},
                  "thumb_tip": {"rows": 3, "cols": 3, "regions": ["thumb_tip"]},
                  "palm": {"rows": 6, "cols": 8,
                           "regions": ["palm_thenar", "palm_hypothenar", "palm_distal"]}}}},
}


def _write(tmp_path, data, name="robot.yaml"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def test_builtins_are_files_equal_to_the_former_builders():
    golden = json.loads(GOLDEN.read_text())  # written from the Python builders before the files
    assert list(EMBODIMENTS)[: len(BUILTIN_EMBODIMENTS)] == list(BUILTIN_EMBODIMENTS) == list(golden)
    for name, want in golden.items():
        emb = get_embodiment(name)
        assert [[f.field, f.slot, list(f.names), f.offset] for f in emb.fields] == want["fields"]
        assert emb.unified_index().tolist() == want["unified_index"]
        assert (emb.native_dim, list(emb.hands), list(emb.tactile_hands), emb.tactile_sensor,
                emb.description) == (want["native_dim"], want["hands"], want["tactile_hands"],
                                     want["tactile_sensor"], want["description"])
        assert embodiment_from_dict(embodiment_to_dict(emb)) == emb  # the writer reads back


def test_a_robot_of_your_own_by_path(tmp_path):
    path = _write(tmp_path, {**UR5E_INSPIRE, "name": "test_ur5e_inspire"})
    n = len(EMBODIMENTS)
    emb = get_embodiment(str(path))
    assert emb.name == "test_ur5e_inspire" and embodiment_id(emb.name) == n  # the next id
    assert load_embodiment(path) is emb and len(EMBODIMENTS) == n + 1  # loaded once
    assert emb.native_dim == 18 and emb.native_names[6:9] == ("eef_pos_0", "eef_pos_1", "eef_pos_2")
    native = torch.randn(5, 18)
    unified = emb.to_unified(native)  # [5, 200]
    assert torch.equal(emb.from_unified(unified), native)  # exact on the mapped dims
    assert int(emb.state_mask().sum()) == 18 and bool((unified[:, ~emb.state_mask()] == 0).all())
    layout = load_taxel_layout("v1", side="right")
    proj = embodiment_projector(emb, layout=layout)
    assert proj.num_cells == 16 + 9 + 48
    cells = torch.zeros(2, 73)
    cells[:, :16] = 1023.0  # the index tip pressed fully
    out = proj(cells)  # [2, 351]
    regions = {layout.region_names[int(r)] for r in layout.taxel_region[out[0] > 0]}
    assert regions == {"index_tip"} and torch.allclose(out[out > 0], torch.ones(()))
    with pytest.raises(ValueError, match=r"reading: values must be in \[0.0, 1023.0\], got 2000.0"):
        proj(torch.full((1, 73), 2000.0))
    other = _write(tmp_path, {**UR5E_INSPIRE, "name": "test_ur5e_inspire", "description": "x"},
                   "other.yaml")
    with pytest.raises(ValueError, match=r"other.yaml: embodiment 'test_ur5e_inspire' is already"):
        get_embodiment(str(other))


def _field(i, **change):
    data = json.loads(json.dumps({**UR5E_INSPIRE, "name": "test_bad"}))
    data["fields"][i].update(change)
    return data


@pytest.mark.parametrize(("data", "message"), [
    (_field(1, slot="eef_positon"), r"fields\[1\]\.slot: unknown slot 'eef_positon'; known: "),
    (_field(0, names=["a"] * 0), r"fields\[0\]\.names: expected a non-empty list"),
    (_field(2, names={"prefix": "r", "count": 0}), r"fields\[2\]\.names: expected a list of names"),
    (_field(3, offset="two"), r"fields\[3\]\.offset: expected an int, got 'two'"),
    (_field(0, names=[f"j{i}" for i in range(8)]), r"fields\[0\]: field 'arm_joints': offset 0 \+ "
                                                   r"size 8 does not fit slot 'arm_joint_position'"),
    (_field(0, sizes=3), r"fields\[0\]: unknown key\(s\) \['sizes'\]"),
    (_field(2, slot="eef_position"), r"robot.yaml: embodiment 'test_bad': fields overlap"),
    (_field(2, names=["eef_pos_0", "b", "c"]), r"duplicate native names \['eef_pos_0'\]"),
    ({**UR5E_INSPIRE, "name": "test_bad", "tactile": {"sensor": "piezo", "hands": ["right"]}},
     r"tactile\.sensor: unknown kind 'piezo'; known: "),
    ({**UR5E_INSPIRE, "name": "test_bad", "hands": ["right", "middle"]},
     r"hands \('right', 'middle'\) must be distinct names from"),
    ({**UR5E_INSPIRE, "name": "test_bad", "arms": 1}, r"robot.yaml: unknown key\(s\) \['arms'\]"),
    ({k: v for k, v in UR5E_INSPIRE.items() if k != "fields"} | {"name": "test_bad"},
     r"robot.yaml: fields: missing"),
    ({**UR5E_INSPIRE, "name": "test_bad", "format": "v0"}, r"format: 'v0', expected"),
    ("name: [unclosed", r"robot.yaml: not valid YAML"),
])
def test_a_malformed_file_is_refused_naming_the_field(tmp_path, data, message):
    path = _write(tmp_path, data)
    n = len(EMBODIMENTS)
    with pytest.raises(EmbodimentFileError, match=message):
        read_embodiment_file(path)
    with pytest.raises(EmbodimentFileError, match=message):
        get_embodiment(str(path))
    assert len(EMBODIMENTS) == n  # nothing registered


def test_a_bad_grid_names_it(tmp_path):
    data = json.loads(json.dumps({**UR5E_INSPIRE, "name": "test_bad_grid"}))
    data["tactile"]["options"]["grids"]["palm"]["regions"] = ["palm_centre"]
    emb = read_embodiment_file(_write(tmp_path, data))
    with pytest.raises(ValueError, match=r"cell_grid: grids\.palm: .*palm_centre"):
        embodiment_projector(emb, layout=load_taxel_layout("v1", side="right"))
    with pytest.raises(EmbodimentFileError, match=r"no such embodiment file"):
        get_embodiment(str(tmp_path / "missing.yaml"))
