"""The restricted MANO unpickler, on synthetic pickles shaped like MANO's (and real files when
TTP_MANO_DIR points at a folder with MANO_RIGHT.pkl / MANO_LEFT.pkl)."""

import io
import os
import pickle
import struct
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import torch

from ttp_rl.hand import (
    HandModel,
    UnsafePickleError,
    load_mano_file,
    make_hand_model,
    vertex_regions,
)


class _Py2Pickler(pickle._Pickler):
    """Writes bytes as Python-2 ``str`` opcodes, as MANO's own (Python 2) pickles hold them."""

    dispatch = pickle._Pickler.dispatch.copy()

    def save_bytes(self, obj):
        n = len(obj)
        op = (
            pickle.SHORT_BINSTRING + bytes([n])
            if n < 256
            else pickle.BINSTRING + struct.pack("<i", n)
        )
        self.write(op + obj)
        self.memoize(obj)

    dispatch[bytes] = save_bytes


@pytest.fixture(scope="module")
def fake_chumpy():
    """A class pickled under the global name ``chumpy.ch.Ch`` with chumpy's ``{'x': ...}`` state."""
    ch_mod = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x
            self._dirty_vars = {"x"}  # chumpy bookkeeping also lands in the pickled state

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    ch_mod.Ch = Ch
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = types.ModuleType("chumpy"), ch_mod
    yield Ch
    for k, v in saved.items():
        if v is None:
            sys.modules.pop(k, None)
        else:
            sys.modules[k] = v


def _mano_dict(params, Ch):
    """A dict laid out like MANO_RIGHT.pkl (chumpy-wrapped arrays, sparse regressor)."""
    kintree = np.stack([params.parents.numpy(), np.arange(16)]).astype(np.int64)
    kintree[0, 0] = 2**32 - 1
    return {
        "v_template": Ch(params.v_template.double().numpy()),
        "f": params.faces.numpy().astype(np.uint32),
        "shapedirs": Ch(params.shapedirs.double().numpy()),
        "posedirs": params.posedirs.double().numpy(),
        "J_regressor": scipy.sparse.csc_matrix(params.J_regressor.double().numpy()),
        "weights": Ch(params.weights.double().numpy()),
        "kintree_table": kintree.astype(np.uint32),
        "hands_components": params.hands_components.double().numpy(),
        "hands_mean": params.hands_mean.double().numpy(),
        "hands_coeffs": np.zeros((3, 45)),
        "J": Ch(np.zeros((16, 3))),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


def _dump(obj, path, protocol=2, py2=True):
    buf = io.BytesIO()
    (_Py2Pickler if py2 else pickle.Pickler)(buf, protocol=protocol).dump(obj)
    path.write_bytes(buf.getvalue())
    return path


@pytest.mark.parametrize(("protocol", "py2"), [(2, True), (1, True), (2, False), (4, False)])
def test_loads_a_mano_like_pickle(tmp_path, right_params, fake_chumpy, protocol, py2):
    path = _dump(_mano_dict(right_params, fake_chumpy), tmp_path / "MANO_RIGHT.pkl", protocol, py2)
    params = load_mano_file(path)
    assert params.name == "mano" and params.side == "right"
    assert params.parents.tolist()[:2] == [-1, 0]
    assert params.tip_vertex_ids.tolist() == [745, 317, 444, 556, 673]
    for name in ("v_template", "shapedirs", "J_regressor", "weights", "hands_mean"):
        torch.testing.assert_close(getattr(params, name), getattr(right_params, name))
    assert torch.equal(params.faces, right_params.faces)
    out = HandModel(params)(torch.zeros(1, 10), torch.zeros(1, 45))
    assert out.vertices.shape == (1, 778, 3)


def test_side_from_name_and_make_hand_model(tmp_path, right_params, fake_chumpy):
    _dump(_mano_dict(right_params, fake_chumpy), tmp_path / "MANO_LEFT.pkl")
    assert load_mano_file(tmp_path / "MANO_LEFT.pkl").side == "left"
    model = make_hand_model("left", mano_dir=tmp_path, flat_hand_mean=True)
    assert model.name == "mano" and model.side == "left" and model.flat_hand_mean
    with pytest.raises(FileNotFoundError, match=r"MANO_RIGHT.pkl"):
        make_hand_model("right", mano_dir=tmp_path)
    _dump(_mano_dict(right_params, fake_chumpy), tmp_path / "hand.pkl")
    with pytest.raises(ValueError, match=r"cannot tell the hand side from the file name"):
        load_mano_file(tmp_path / "hand.pkl")
    assert load_mano_file(tmp_path / "hand.pkl", side="right").side == "right"


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_hostile_pickle_is_refused_without_running(tmp_path, right_params, fake_chumpy):
    marker = tmp_path / "pwned"
    data = _mano_dict(right_params, fake_chumpy)
    data["hands_mean"] = _Evil(marker)
    path = _dump(data, tmp_path / "MANO_RIGHT.pkl", protocol=2, py2=False)
    with pytest.raises(UnsafePickleError, match=r"refusing to load global posix\.system") as info:
        load_mano_file(path)
    assert str(path) in str(info.value)
    assert not marker.exists()
    path = _dump({"v_template": eval}, tmp_path / "MANO_RIGHT.pkl", protocol=4, py2=False)
    with pytest.raises(UnsafePickleError, match=r"builtins\.eval"):
        load_mano_file(path)


def test_truncated_missing_key_and_bad_shape(tmp_path, right_params, fake_chumpy):
    good = _dump(_mano_dict(right_params, fake_chumpy), tmp_path / "MANO_RIGHT.pkl")
    blob = good.read_bytes()
    cut = tmp_path / "cut" / "MANO_RIGHT.pkl"
    cut.parent.mkdir()
    cut.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(ValueError, match=r"cut/MANO_RIGHT.pkl'?: not a readable MANO pickle"):
        load_mano_file(cut)
    data = _mano_dict(right_params, fake_chumpy)
    del data["posedirs"]
    missing = _dump(data, tmp_path / "missing_RIGHT.pkl")
    with pytest.raises(ValueError, match=r"missing_RIGHT.pkl'?: missing key\(s\) \['posedirs'\]"):
        load_mano_file(missing)
    data = _mano_dict(right_params, fake_chumpy)
    data["v_template"] = fake_chumpy(np.zeros((777, 3)))
    bad = _dump(data, tmp_path / "bad_RIGHT.pkl")
    with pytest.raises(
        ValueError, match=r"bad_RIGHT.pkl.*'v_template' has shape \[777, 3\], expected \[778, 3\]"
    ):
        load_mano_file(bad)
    _dump([1, 2, 3], tmp_path / "list_RIGHT.pkl")
    with pytest.raises(ValueError, match=r"expected a dict at the top level, got list"):
        load_mano_file(tmp_path / "list_RIGHT.pkl")


MANO_DIR = os.environ.get("TTP_MANO_DIR")


@pytest.mark.skipif(
    not MANO_DIR, reason="set TTP_MANO_DIR to a folder with the licensed MANO files"
)
@pytest.mark.parametrize("side", ["right", "left"])
def test_real_mano_files(side):
    path = Path(MANO_DIR) / f"MANO_{side.upper()}.pkl"
    params = load_mano_file(path)
    assert params.side == side
    model = HandModel(params, flat_hand_mean=True)
    out = model(torch.zeros(1, 10), torch.zeros(1, 45))
    torch.testing.assert_close(out.vertices[0], params.v_template, atol=1e-6, rtol=0)
    regions = vertex_regions(params)
    assert regions.count("palm") > 100 and "index_tip" in regions
