"""Array plumbing of the viewers: tensors/arrays to checked numpy, images to uint8 HWC."""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["as_array", "check_shape", "image_hwc"]


def as_array(x: object, name: str, dtype=np.float32) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    a = np.asarray(x)
    if dtype is not None and a.dtype != dtype:
        a = a.astype(dtype)
    elif not a.flags.writeable:
        a = a.copy()  # torch.from_numpy needs a writable array
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        idx = [int(i) for i in np.argwhere(~np.isfinite(a))[0]]
        raise ValueError(f"{name}: non-finite value {float(a[tuple(idx)])!r} at index {idx}")
    return a


def check_shape(a: np.ndarray, name: str, shape: tuple[int | None, ...], text: str) -> None:
    ok = a.ndim == len(shape) and all(s is None or d == s for d, s in zip(a.shape, shape))
    if not ok:
        raise ValueError(f"{name}: expected shape {text}, got {list(a.shape)}")


def image_hwc(image: object, name: str) -> np.ndarray:
    """An image ``[H, W, 3]`` or ``[3, H, W]`` (uint8, or float in [0, 1]) -> uint8 ``[H, W, 3]``."""
    a = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3):
        a = np.moveaxis(a, 0, -1)  # [3, H, W] -> [H, W, 3]
    if a.ndim != 3 or a.shape[-1] not in (1, 3):
        raise ValueError(f"camera {name!r}: expected an image [H, W, 3] or [3, H, W], got {list(a.shape)}")
    if a.dtype != np.uint8:
        if a.dtype.kind != "f" or not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
            raise ValueError(
                f"camera {name!r}: a non-uint8 image must be float in [0, 1], got dtype {a.dtype} "
                f"range [{a.min()!r}, {a.max()!r}]"
            )
        a = np.rint(a * 255).astype(np.uint8)
    return a
