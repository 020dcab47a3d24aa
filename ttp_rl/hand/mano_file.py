"""Read a user's licensed MANO file (``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``) safely.

MANO's pickles are Python-2 pickles holding numpy arrays, a ``scipy.sparse.csc_matrix``
(``J_regressor``) and chumpy ``Ch`` objects. Loading them with :mod:`pickle` would need chumpy
and would execute whatever the file names. Here a restricted :class:`pickle.Unpickler`
resolves only the few globals such files use:

- numpy array / dtype / scalar reconstruction,
- ``scipy.sparse`` csc matrices, mapped to a stand-in that keeps their ``data``, ``indices``,
  ``indptr`` and shape (densified here; scipy itself is never called),
- any ``chumpy.*`` class, mapped to a stand-in that keeps the wrapped array (chumpy pickles its
  state as a dict whose ``'x'`` entry is the value),
- ``copy_reg._reconstructor`` / ``__builtin__.object``, which Python-2 pickles use to rebuild
  the two stand-ins (restricted to them), plain containers that can sit in a chumpy object's
  state (``set``, ``frozenset``, ``bytearray``, ``complex``, ``slice``, ``OrderedDict``), and ``_codecs.encode`` (restricted to latin-1 text),
  with which Python 3 writes bytes into protocol-2 pickles (MANO files re-saved without chumpy).

Every other global is refused with :class:`UnsafePickleError`, naming it and the file, before
anything is called. This follows the MANO file layout (``v_template``, ``f``, ``shapedirs``,
``posedirs``, ``J_regressor``, ``weights``, ``kintree_table``, ``hands_components``,
``hands_mean``); the code is ttp_rl's own (neither chumpy nor smplx/manopth is used).
"""

from __future__ import annotations

import pickle
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ttp_rl.hand.params import HandParams

__all__ = ["load_mano_file", "UnsafePickleError", "MANO_TIP_VERTEX_IDS", "REQUIRED_MANO_KEYS"]

#: MANO fingertip vertices (thumb, index, middle, ring, little), the ids commonly used with
#: MANO's 778-vertex topology (both sides share it).
MANO_TIP_VERTEX_IDS: tuple[int, ...] = (745, 317, 444, 556, 673)
REQUIRED_MANO_KEYS: tuple[str, ...] = (
    "v_template", "f", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table",
    "hands_components", "hands_mean",
)  # fmt: skip


class UnsafePickleError(pickle.UnpicklingError, ValueError):
    """A pickle asked for a global outside the MANO allow-list."""


class _ChStandIn:
    """Replaces any chumpy class: keeps the wrapped array (chumpy's state dict key ``'x'``)."""

    def __setstate__(self, state: Any) -> None:
        self.state = state

    @property
    def x(self) -> Any:
        state = self.state
        if isinstance(state, dict):
            for key in ("x", "a", "r"):
                if key in state:
                    return state[key]
        raise ValueError(f"chumpy object without an 'x' entry (state keys: {_keys(state)})")


class _SparseStandIn:
    """Replaces ``scipy.sparse.csc_matrix``: keeps its arrays and densifies them."""

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def toarray(self) -> np.ndarray:
        s = self.state
        if not isinstance(s, dict) or not {"data", "indices", "indptr"} <= set(s):
            raise ValueError(f"sparse matrix state lacks data/indices/indptr (keys: {_keys(s)})")
        shape = s.get("_shape", s.get("shape"))
        data, indices, indptr = (np.asarray(s[k]) for k in ("data", "indices", "indptr"))
        n_rows, n_cols = (int(n) for n in shape)
        if indptr.shape != (n_cols + 1,) or indices.shape != data.shape:
            raise ValueError(
                f"inconsistent csc matrix: shape {shape}, indptr {indptr.shape}, "
                f"indices {indices.shape}, data {data.shape}"
            )
        dense = np.zeros((n_rows, n_cols), dtype=np.float64)
        cols = np.repeat(np.arange(n_cols), np.diff(indptr))
        np.add.at(dense, (indices, cols), data)
        return dense


def _keys(state: Any) -> list[str]:
    return sorted(map(str, state)) if isinstance(state, dict) else [type(state).__name__]


def _reconstructor(cls: type, base: type, state: Any) -> object:
    """``copy_reg._reconstructor`` restricted to the stand-ins (``base`` must be ``object``)."""
    if cls not in (_ChStandIn, _SparseStandIn) or base is not object or state is not None:
        raise UnsafePickleError(f"copy_reg._reconstructor called on {cls!r} / {base!r}")
    return object.__new__(cls)


def _latin1_encode(text: Any, encoding: str = "utf-8") -> bytes:
    """``_codecs.encode`` restricted to turning latin-1 text into bytes."""
    if not isinstance(text, str) or encoding.lower().replace("_", "-") not in ("latin1", "latin-1"):
        raise UnsafePickleError(f"_codecs.encode called with {type(text).__name__}, {encoding!r}")
    return text.encode("latin1")


def _numpy_global(name: str) -> Any:
    from numpy._core import multiarray

    return {"_reconstruct": multiarray._reconstruct, "scalar": multiarray.scalar}.get(name)


# plain containers that may sit in a chumpy object's state (calling them runs no user code)
_SAFE_BUILTINS: dict[str, type] = {
    "object": object,
    "set": set,
    "frozenset": frozenset,
    "bytearray": bytearray,
    "complex": complex,
    "slice": slice,
}


class _ManoUnpickler(pickle.Unpickler):
    def __init__(self, file, path: str) -> None:
        super().__init__(file, encoding="latin1")
        self._path = path

    def find_class(self, module: str, name: str) -> Any:
        found: Any = None
        if module in ("numpy.core.multiarray", "numpy._core.multiarray"):
            found = _numpy_global(name)
        elif module == "numpy" and name in ("ndarray", "dtype"):
            found = getattr(np, name)
        elif module in ("scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse") and name == (
            "csc_matrix"
        ):
            found = _SparseStandIn
        elif module == "chumpy" or module.startswith("chumpy."):
            found = _ChStandIn
        elif module in ("copy_reg", "copyreg") and name == "_reconstructor":
            found = _reconstructor
        elif module in ("__builtin__", "builtins") and name in _SAFE_BUILTINS:
            found = _SAFE_BUILTINS[name]
        elif module == "collections" and name == "OrderedDict":
            found = OrderedDict
        elif module == "_codecs" and name == "encode":
            found = _latin1_encode
        if found is None:
            raise UnsafePickleError(
                f"{self._path!r}: refusing to load global {module}.{name} (not part of a MANO "
                "file; only numpy arrays, scipy csc matrices and chumpy arrays are allowed)"
            )
        return found


def _to_array(value: Any, key: str, path: str) -> np.ndarray:
    while isinstance(value, _ChStandIn):  # (a Ch may wrap another Ch)
        value = value.x
    if isinstance(value, _SparseStandIn):
        return value.toarray()
    try:
        return np.asarray(value)
    except Exception as e:  # noqa: BLE001 -- report which key could not be converted
        raise ValueError(f"{path!r}: key {key!r} is not array-like ({type(value).__name__})") from e


def load_mano_file(
    path: str | Path, *, side: str | None = None, tip_vertex_ids: tuple[int, ...] | None = None
) -> HandParams:
    """Load ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` into a validated :class:`HandParams`.

    Args:
        path: the pickle file.

    Keyword Args:
        side: ``"right"`` / ``"left"``; by default read from the file name (``RIGHT``/``LEFT``).
        tip_vertex_ids: fingertip vertex ids (thumb, index, middle, ring, little); default
            :data:`MANO_TIP_VERTEX_IDS`.

    Raises:
        UnsafePickleError: the file names a global outside the allow-list (nothing is run).
        ValueError: the file is truncated or corrupt, lacks a key, or has wrong shapes.

    Returns:
        ``HandParams`` with ``name="mano"``. ``parents`` is ``kintree_table[0]`` with the root
        set to -1.
    """
    path = Path(path)
    where = str(path)
    if side is None:
        upper = path.name.upper()
        side = "left" if "LEFT" in upper else "right" if "RIGHT" in upper else None
        if side is None:
            raise ValueError(
                f"{where!r}: cannot tell the hand side from the file name; pass side='right' "
                "or side='left'"
            )
    if side not in ("right", "left"):
        raise ValueError(f"{where!r}: side must be 'right' or 'left', got {side!r}")
    try:
        with path.open("rb") as fh:
            data = _ManoUnpickler(fh, where).load()
    except UnsafePickleError:
        raise
    except FileNotFoundError:
        raise
    except Exception as e:  # truncated / corrupt pickles raise many exception types
        raise ValueError(f"{where!r}: not a readable MANO pickle ({type(e).__name__}: {e})") from e
    if not isinstance(data, dict):
        raise ValueError(f"{where!r}: expected a dict at the top level, got {type(data).__name__}")
    missing = [k for k in REQUIRED_MANO_KEYS if k not in data]
    if missing:
        raise ValueError(f"{where!r}: missing key(s) {missing}; present: {sorted(data)}")
    arr = {k: _to_array(data[k], k, where) for k in REQUIRED_MANO_KEYS}

    def f32(key: str) -> torch.Tensor:
        try:
            return torch.as_tensor(np.ascontiguousarray(arr[key], dtype=np.float32))
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where!r}: key {key!r} is not numeric: {e}") from e

    kintree = np.asarray(arr["kintree_table"]).astype(np.int64)
    if kintree.ndim != 2 or kintree.shape[0] != 2:
        raise ValueError(
            f"{where!r}: key 'kintree_table' has shape {kintree.shape}, expected (2, 16)"
        )
    parents = kintree[0].copy()
    parents[0] = -1  # MANO stores the root's parent as 2**32 - 1
    ids = MANO_TIP_VERTEX_IDS if tip_vertex_ids is None else tuple(tip_vertex_ids)
    params = HandParams(
        v_template=f32("v_template"),
        faces=torch.as_tensor(np.asarray(arr["f"]).astype(np.int64)),
        shapedirs=f32("shapedirs"),
        posedirs=f32("posedirs"),
        J_regressor=f32("J_regressor"),
        weights=f32("weights"),
        parents=torch.as_tensor(parents),
        hands_components=f32("hands_components"),
        hands_mean=f32("hands_mean"),
        tip_vertex_ids=torch.tensor(ids, dtype=torch.long),
        side=side,
        name="mano",
    )
    try:
        return params.validate()
    except ValueError as e:
        raise ValueError(f"{where!r}: {e}") from e
