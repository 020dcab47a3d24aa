"""Training checkpoints: safetensors + JSON, written atomically, loaded without unpickling.

A checkpoint is a directory ``<ckpt_root>/step_<N>/`` holding::

    model.safetensors       the policy's state_dict (tensors only)
    optimizer.safetensors   every tensor of the optimizer state, keyed "state.<param>.<name>"
    extra.safetensors       any other named tensors (normaliser statistics, torch RNG state, ...)
    state.json              step, config, scheduler state, optimizer param groups and scalar state,
                            Python and NumPy RNG states, free-form metadata

It is first written to a hidden temporary directory beside it and renamed into place (``rename`` is
atomic on POSIX), and only then does ``<ckpt_root>/latest`` (a one-line text file, itself replaced
atomically) point at it. A kill at any moment leaves either the previous checkpoint or the new one,
never a half-written directory that :func:`load_checkpoint` would read. A checkpoint being deleted
(pruned, or replaced by a rewrite of its step) is first renamed to a hidden name, so no
half-deleted ``step_*`` either; the hidden debris of a killed writer is swept by the next save.
``benchmarks/soak_kill.py`` kills runs inside each of these moments and checks both claims.
Loading reads safetensors and JSON only: no pickle, so a checkpoint cannot execute code.
"""

from __future__ import annotations

import json
import logging
import os
import random
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

__all__ = [
    "Checkpoint",
    "save_checkpoint",
    "load_checkpoint",
    "checkpoint_state",
    "latest_checkpoint",
    "optimizer_state_to_flat",
    "optimizer_state_from_flat",
    "capture_rng_state",
    "seed_rngs",
    "restore_rng_state",
    "CheckpointError",
]

log = logging.getLogger(__name__)
_LATEST = "latest"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or incompatible; the message names the file and field."""


@dataclass
class Checkpoint:
    """What :func:`load_checkpoint` returns."""

    path: Path
    step: int
    model: dict[str, torch.Tensor]
    optimizer: dict[str, Any] | None
    extra: dict[str, torch.Tensor]
    state: dict[str, Any] = field(default_factory=dict)


def _jsonable(x: Any) -> Any:
    if isinstance(x, torch.Tensor):
        if x.numel() != 1:
            raise TypeError(f"non-scalar tensor of shape {list(x.shape)} cannot go to JSON")
        return x.item()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def optimizer_state_to_flat(state_dict: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict]:
    """Split ``optimizer.state_dict()`` into tensors (for safetensors) and a JSON-able rest."""
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, pstate in state_dict["state"].items():
        for name, value in pstate.items():
            if isinstance(value, torch.Tensor):  # incl. 0-dim ones such as Adam's `step`
                tensors[f"state.{pid}.{name}"] = value.detach().contiguous().cpu()
            else:
                scalars.setdefault(str(pid), {})[name] = _jsonable(value)
    meta = {"param_groups": _jsonable(state_dict["param_groups"]), "scalars": scalars}
    return tensors, meta


def optimizer_state_from_flat(tensors: dict[str, torch.Tensor], meta: dict) -> dict[str, Any]:
    """Inverse of :func:`optimizer_state_to_flat`."""
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        _, pid, name = key.split(".", 2)
        state.setdefault(int(pid), {})[name] = value
    for pid, values in meta.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(values)
    groups = meta["param_groups"]
    for g in groups:  # JSON turned tuples (Adam's betas) into lists
        for k, v in list(g.items()):
            if k != "params" and isinstance(v, list):
                g[k] = tuple(v)
    return {"state": state, "param_groups": groups}


def seed_rngs(seed: int) -> None:
    """Seed torch (CPU and CUDA), Python's ``random`` and NumPy's global generator: a fresh run's
    RNG states are then a function of ``seed`` (all three go into every checkpoint, and a
    resumed run restores them), so a run killed and resumed ends with the same states as one
    that was not."""
    torch.manual_seed(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - the legacy global generator is the one seeded


def capture_rng_state() -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Torch (CPU and CUDA) RNG states as tensors; Python and NumPy states as JSON."""
    tensors = {"rng.torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        for i, s in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng.cuda.{i}"] = s
    py = random.getstate()
    np_state = np.random.get_state()  # noqa: NPY002 - user code may use the legacy global RNG
    meta = {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": [np_state[0], np_state[1].tolist(), *[_jsonable(v) for v in np_state[2:]]],
    }
    return tensors, meta


def restore_rng_state(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng_state`."""
    torch.set_rng_state(tensors["rng.torch"])
    cuda = sorted(k for k in tensors if k.startswith("rng.cuda."))
    if cuda and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([tensors[k] for k in cuda])
    v, internal, gauss = meta["python"]
    random.setstate((v, tuple(internal), gauss))
    name, keys, pos, has_gauss, cached = meta["numpy"]
    np.random.set_state((name,  # noqa: NPY002
                          np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))


def _atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_checkpoint(
    root: str | os.PathLike,
    *,
    step: int,
    model_state: dict[str, torch.Tensor],
    optimizer_state: dict[str, Any] | None = None,
    extra_tensors: dict[str, torch.Tensor] | None = None,
    state: dict[str, Any] | None = None,
    include_rng: bool = True,
    keep_last: int | None = 2,
) -> Path:
    """Write checkpoint ``step`` under ``root`` atomically and point ``root/latest`` at it.

    Keyword Args:
        step: the optimisation step the state belongs to (after ``step`` updates).
        model_state: ``model.state_dict()`` (shared storages are copied apart).
        optimizer_state: ``optimizer.state_dict()`` or None.
        extra_tensors: other named tensors (e.g. ``normalizer.state_dict()`` with a prefix).
        state: JSON-able metadata (config, scheduler state, data position, ...).
        include_rng: also store the torch / Python / NumPy RNG states (for exact resume).
        keep_last: delete older ``step_*`` directories beyond this many (None keeps all).

    Returns:
        The checkpoint directory.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for debris in [*root.glob(".step_*"), *root.glob(f".{_LATEST}.*")]:
        # left by a writer killed mid-write (a root has one writer, the main rank)
        if debris.is_dir():
            shutil.rmtree(debris, ignore_errors=True)
        else:
            debris.unlink(missing_ok=True)
    final = root / f"step_{step:08d}"
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".step_{step:08d}.", suffix=".tmp"))
    try:
        save_file({k: v.detach().contiguous().cpu().clone() for k, v in model_state.items()},
                  str(tmp / "model.safetensors"))
        meta: dict[str, Any] = {"step": int(step), "format": "ttp_rl-checkpoint-v1"}
        meta["state"] = _jsonable(state or {})
        if optimizer_state is not None:
            opt_tensors, opt_meta = optimizer_state_to_flat(optimizer_state)
            save_file(opt_tensors, str(tmp / "optimizer.safetensors"))
            meta["optimizer"] = opt_meta
        extra = {k: v.detach().contiguous().cpu().clone() for k, v in (extra_tensors or {}).items()}
        if include_rng:
            rng_tensors, rng_meta = capture_rng_state()
            extra.update(rng_tensors)
            meta["rng"] = rng_meta
        save_file(extra, str(tmp / "extra.safetensors"))
        (tmp / "state.json").write_text(json.dumps(meta, indent=1))
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        if final.exists():  # written before by a run killed before it moved `latest`
            _remove(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _atomic_write_text(root / _LATEST, final.name + "\n")
    if keep_last is not None:
        old = sorted(p for p in root.glob("step_*") if p.is_dir() and p != final)
        for p in old[: max(0, len(old) - (keep_last - 1))]:
            _remove(p)
    log.info("saved checkpoint %s", final)
    return final


def _remove(path: Path) -> None:
    """Delete a checkpoint directory: first renamed to a hidden name (atomic), so a kill midway
    never leaves a half-deleted ``step_*`` under its own name; the next save sweeps the rest."""
    trash = path.with_name(f".{path.name}.trash-{os.getpid()}")
    os.replace(path, trash)
    shutil.rmtree(trash, ignore_errors=True)


def latest_checkpoint(root: str | os.PathLike) -> Path | None:
    """The directory ``root/latest`` points at, or None if there is no checkpoint yet."""
    root = Path(root)
    pointer = root / _LATEST
    if not pointer.exists():
        return None
    path = root / pointer.read_text().strip()
    if not (path / "state.json").exists():
        raise CheckpointError(f"{pointer}: points at {path.name!r}, which has no state.json")
    return path


def _read_meta(path: Path) -> tuple[Path, dict[str, Any]]:
    """A checkpoint directory (or a root holding ``latest``) and its checked ``state.json``."""
    if (path / _LATEST).exists():
        path = latest_checkpoint(path)  # type: ignore[assignment]
    state_file = path / "state.json"
    if not state_file.exists():
        raise CheckpointError(f"{path}: not a ttp_rl checkpoint (no state.json)")
    try:
        meta = json.loads(state_file.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{state_file}: unreadable JSON ({e})") from e
    if meta.get("format") != "ttp_rl-checkpoint-v1":
        raise CheckpointError(f"{state_file}: unknown format {meta.get('format')!r}")
    return path, meta


def checkpoint_state(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON ``state`` a checkpoint was saved with (``extra_state``, evals, ...), without
    reading its tensors."""
    return _read_meta(Path(path))[1].get("state", {})


def load_checkpoint(path: str | os.PathLike, *, restore_rng: bool = False) -> Checkpoint:
    """Read a checkpoint directory (or a root holding ``latest``) without unpickling anything."""
    path, meta = _read_meta(Path(path))
    state_file = path / "state.json"
    try:
        model = load_file(str(path / "model.safetensors"))
        extra = load_file(str(path / "extra.safetensors"))
        optimizer = None
        if "optimizer" in meta:
            optimizer = optimizer_state_from_flat(
                load_file(str(path / "optimizer.safetensors")), meta["optimizer"]
            )
    except Exception as e:  # safetensors raises its own error types
        raise CheckpointError(f"{path}: cannot read tensors ({type(e).__name__}: {e})") from e
    if restore_rng:
        if "rng" not in meta:
            raise CheckpointError(f"{state_file}: no RNG state stored")
        restore_rng_state(extra, meta["rng"])
    return Checkpoint(path=path, step=int(meta["step"]), model=model, optimizer=optimizer,
                      extra={k: v for k, v in extra.items() if not k.startswith("rng.")},
                      state=meta.get("state", {}))
