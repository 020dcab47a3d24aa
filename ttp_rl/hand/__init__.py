"""Hand models with MANO's interface: LBS in torch, a safe MANO-file reader, a stand-in hand.

>>> import torch
>>> from ttp_rl.hand import make_hand_model
>>> model = make_hand_model("left")  # the shipped stand-in (MANO files need mano_dir=...)
>>> model(torch.zeros(2, 10), torch.zeros(2, 45)).joints.shape
torch.Size([2, 21, 3])
"""

from __future__ import annotations

from pathlib import Path

from ttp_rl.hand.mano_file import UnsafePickleError, load_mano_file
from ttp_rl.hand.model import OPENPOSE_ORDER, HandModel, HandOutput
from ttp_rl.hand.params import JOINT_NAMES, KEYPOINT_NAMES, HandParams
from ttp_rl.hand.regions import REGION_NAMES, region_masks, vertex_regions
from ttp_rl.hand.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from ttp_rl.hand.standin import load_standin_hand, mirror_hand_params

__all__ = [
    "HandParams",
    "HandModel",
    "HandOutput",
    "JOINT_NAMES",
    "KEYPOINT_NAMES",
    "OPENPOSE_ORDER",
    "REGION_NAMES",
    "UnsafePickleError",
    "axis_angle_to_matrix",
    "load_hand_params",
    "load_mano_file",
    "load_standin_hand",
    "make_hand_model",
    "matrix_to_axis_angle",
    "mirror_hand_params",
    "region_masks",
    "vertex_regions",
]


def load_hand_params(side: str = "right", mano_dir: str | Path | None = None) -> HandParams:
    """MANO's ``MANO_{RIGHT,LEFT}.pkl`` from ``mano_dir`` when given, else the stand-in hand."""
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    if mano_dir is None:
        return load_standin_hand(side)
    path = Path(mano_dir) / f"MANO_{side.upper()}.pkl"
    if not path.is_file():
        raise FileNotFoundError(
            f"no MANO file {str(path)!r} (expected MANO_RIGHT.pkl / MANO_LEFT.pkl in "
            f"mano_dir={str(mano_dir)!r}); pass mano_dir=None to use the stand-in hand"
        )
    return load_mano_file(path, side=side)


def make_hand_model(
    side: str = "right", mano_dir: str | Path | None = None, flat_hand_mean: bool = False
) -> HandModel:
    """A :class:`HandModel` of MANO files in ``mano_dir`` when given, else of the stand-in."""
    return HandModel(load_hand_params(side, mano_dir), flat_hand_mean=flat_hand_mean)
