"""``log_rollout`` and ``log_predictions``: whole rollouts and validation batches to rerun.

Both take a :class:`~ttp_rl.viz.rerun_log.RerunLogger` or a path (then an ``.rrd`` file is
written there and closed), and plain tensors / arrays as keyword arguments; ``log_rollout`` also
reads a TorchRL rollout TensorDict ``[T]`` (:mod:`ttp_rl.keys` layout) for whatever is not given
explicitly.

Recipes (``log.rerun=true``):

- ``pretrain_bc.py``, validation: ``log_predictions(rlog, out, step=global_step,
  state_normalizer=..., action_normalizer=..., max_samples=4)`` with ``out = policy(batch)``
  (holding ``("vla_action", "sample")`` and ``("vla_tactile", "sample")``) and
  ``rlog = RerunLogger(path=run_dir / "rerun" / "val.rrd")`` opened once per run.
- ``posttrain_plugin.py``, evaluation: ``log_rollout(run_dir / "rerun" / f"eval_{i}.rrd",
  rollout=td)`` for an env rollout ``td`` (``env.rollout(...)``), or with explicit arrays.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from ttp_rl import keys
from ttp_rl.spaces.embodiments import embodiment_name, get_embodiment
from ttp_rl.spaces.normalizer import Normalizer
from ttp_rl.viz.rerun_log import RerunLogger

__all__ = ["log_rollout", "log_predictions", "rollout_arrays"]

Target = RerunLogger | str | os.PathLike


def _open(target: Target, logger_kwargs: dict) -> tuple[RerunLogger, bool]:
    if isinstance(target, RerunLogger):
        if logger_kwargs:
            raise ValueError(f"logger options {sorted(logger_kwargs)} apply only when a path is given")
        return target, False
    return RerunLogger(path=target, **logger_kwargs), True


def _strings(value: object) -> list[str] | str | None:
    if value is None:
        return None
    if isinstance(value, str):
        return value
    if hasattr(value, "tolist"):
        out = value.tolist()
        return out if isinstance(out, list) else str(out)
    return str(getattr(value, "data", value))


def rollout_arrays(
    rollout: TensorDictBase,
    *,
    contact_points_key: NestedKey | None = None,
    contact_forces_key: NestedKey | None = None,
) -> dict[str, object]:
    """The :func:`log_rollout` keyword arguments found in a rollout TensorDict ``[T]``.

    Reads (when present) ``IMAGE_KEY [T, V, 3, H, W]``, ``TACTILE_KEY [T, hands, 351]``,
    ``TACTILE_AVAILABLE_KEY``, ``STATE_KEY [T, 200]``, ``STATE_MASK_KEY``, ``ACTION_KEY`` (only when it is the
    unified ``[T, 200]``), ``ACTION_SAMPLE_KEY [T, K, 200]``, ``TACTILE_SAMPLE_KEY``, the
    metrics under ``("next", "info")`` (else ``"info"``; ``success`` separately),
    ``INSTRUCTION_KEY`` and ``EMBODIMENT_KEY``; contact points / forces ``[T, P, 3]`` from the
    given keys.
    """
    if rollout.batch_dims != 1:
        raise ValueError(f"rollout: expected a TensorDict with batch size [T], got {list(rollout.batch_size)}")
    present = set(rollout.keys(include_nested=True, leaves_only=True))
    out: dict[str, object] = {}
    simple = {
        "images": keys.IMAGE_KEY,
        "tactile": keys.TACTILE_KEY,
        "tactile_available": keys.TACTILE_AVAILABLE_KEY,
        "state": keys.STATE_KEY,
        "state_mask": keys.STATE_MASK_KEY,
        "pred_action": keys.ACTION_SAMPLE_KEY,
        "pred_tactile": keys.TACTILE_SAMPLE_KEY,
    }
    for name, key in simple.items():
        if key in present:
            out[name] = rollout.get(key)
    if keys.ACTION_KEY in present and rollout.get(keys.ACTION_KEY).shape[-1:] == (keys.ACTION_DIM,):
        out["action"] = rollout.get(keys.ACTION_KEY)
    for name, key in (("contact_points", contact_points_key), ("contact_forces", contact_forces_key)):
        if key is not None:
            if rollout.get(key, None) is None:
                raise KeyError(f"rollout: no key {key!r} (given as {name}_key)")
            out[name] = rollout.get(key)
    info = None
    for root in (("next", keys.ENV_INFO_KEY), (keys.ENV_INFO_KEY,)):
        if rollout.get(root, None) is not None:
            info = rollout.get(root)
            break
    if info is not None:
        metrics = {}
        for k, v in info.items(include_nested=True, leaves_only=True):
            if not isinstance(v, torch.Tensor):
                continue
            name = k if isinstance(k, str) else "/".join(k)
            if name == keys.SUCCESS_KEY[-1]:
                out["success"] = v
            else:
                metrics[name] = v
        if metrics:
            out["metrics"] = metrics
    if keys.INSTRUCTION_KEY in rollout.keys():
        out["instruction"] = _strings(rollout.get(keys.INSTRUCTION_KEY))
    if keys.EMBODIMENT_KEY in present:
        ids = rollout.get(keys.EMBODIMENT_KEY).reshape(-1).unique()
        if ids.numel() != 1:
            raise ValueError(f"rollout: several embodiments {ids.tolist()} in one rollout")
        out["embodiment"] = embodiment_name(int(ids[0]))
    return out


def log_rollout(
    target: Target,
    *,
    rollout: TensorDictBase | None = None,
    images: Mapping[str, object] | object | None = None,
    tactile: object | None = None,
    tactile_available: object | None = None,
    state: object | None = None,
    state_mask: object | None = None,
    action: object | None = None,
    action_mask: object | None = None,
    pred_action: object | None = None,
    pred_tactile: object | None = None,
    contact_points: Sequence[object] | object | None = None,
    contact_forces: Sequence[object] | object | None = None,
    metrics: Mapping[str, object] | None = None,
    success: object | None = None,
    instruction: str | Sequence[str] | None = None,
    embodiment: str | None = None,
    first_step: int = 0,
    contact_points_key: NestedKey | None = None,
    contact_forces_key: NestedKey | None = None,
    **logger_kwargs: object,
) -> Path | None:
    """Log a rollout of ``T`` control steps, one step per tick of the ``step`` timeline.

    Args:
        target: a :class:`RerunLogger`, or a path for a new ``.rrd`` file.

    Keyword Args:
        rollout: a rollout TensorDict ``[T]`` read by :func:`rollout_arrays`; explicit
            arguments take precedence over what it holds.
        images: ``{camera: [T, H, W, 3] or [T, 3, H, W]}`` or a stack ``[T, V, 3, H, W]``.
        tactile / tactile_available: ``[T, hands, 351]`` / ``[T, hands]``.
        state / action: ``[T, 200]`` (raw units); state_mask: bool ``[T, 200]`` (hides human
            hands the state does not use); action_mask: ``[200]``.
        pred_action / pred_tactile: per-step predicted chunks ``[T, K, 200]`` /
            ``[T, K, hands, 351]``.
        contact_points / contact_forces: ``[T, P, 3]``, or sequences of ``[P_t, 3]`` (the
            number of contacts may change per step).
        metrics: ``{name: [T] or [T, n]}``; success: bool ``[T]``.
        instruction: one string, or one per step.
        embodiment: registry name (``"human_mano"`` poses the hand model).
        first_step: timeline value of the first step.
        contact_points_key / contact_forces_key: where ``rollout`` holds contacts.
        **logger_kwargs: :class:`RerunLogger` options when ``target`` is a path.

    Returns:
        The ``.rrd`` path when ``target`` was a path, else None.
    """
    found = {} if rollout is None else rollout_arrays(
        rollout, contact_points_key=contact_points_key, contact_forces_key=contact_forces_key
    )
    given = {
        "images": images, "tactile": tactile, "tactile_available": tactile_available,
        "state": state, "state_mask": state_mask, "action": action, "pred_action": pred_action,
        "pred_tactile": pred_tactile, "contact_points": contact_points,
        "contact_forces": contact_forces, "metrics": metrics, "success": success,
        "instruction": instruction, "embodiment": embodiment,
    }  # fmt: skip
    args = {**found, **{k: v for k, v in given.items() if v is not None}}
    embodiment = args.pop("embodiment", None)
    instruction = args.pop("instruction", None)
    metrics = args.pop("metrics", None) or {}
    per_step = {k: v for k, v in args.items() if v is not None}
    cams = per_step.pop("images", None)
    if cams is not None and not isinstance(cams, Mapping):  # a stack [T, V, 3, H, W]
        cams = {f"view{v}": cams[:, v] for v in range(cams.shape[1])}
    lengths = {f"images[{c!r}]": len(v) for c, v in (cams or {}).items()}
    lengths.update({k: len(v) for k, v in per_step.items()})
    lengths.update({f"metrics[{k!r}]": len(v) for k, v in metrics.items()})
    if isinstance(instruction, list):
        lengths["instruction"] = len(instruction)
    if not lengths:
        raise ValueError("log_rollout: nothing to log (no per-step array and no rollout)")
    if len(set(lengths.values())) != 1:
        raise ValueError(f"log_rollout: per-step arrays disagree on the number of steps T: {lengths}")
    steps = next(iter(lengths.values()))
    logger, owned = _open(target, logger_kwargs)
    try:
        for t in range(steps):
            logger.log_step(
                first_step + t,
                images=None if not cams else {c: v[t] for c, v in cams.items()},
                **{k: v[t] for k, v in per_step.items()},
                action_mask=action_mask,
                metrics={k: v[t] for k, v in metrics.items()},
                instruction=instruction[t] if isinstance(instruction, list) else instruction,
                embodiment=embodiment,
            )
    finally:
        if owned:
            logger.close()
    return logger.path if owned else None


@torch.no_grad()
def log_predictions(
    target: Target,
    batch: TensorDictBase,
    *,
    step: int,
    max_samples: int = 4,
    state_normalizer: Normalizer | None = None,
    action_normalizer: Normalizer | None = None,
    **logger_kwargs: object,
) -> Path | None:
    """Log a policy's predictions on a validation batch (training sample layout, batch ``[B]``).

    Sample ``i < max_samples`` goes under ``val/sample<i>/...`` at ``step`` (the training step)
    on the ``step`` timeline: the observation images, measured touch on the hands posed by the
    state, the predicted tactile chunk (``TACTILE_SAMPLE_KEY``) on hands posed by the predicted
    action (``ACTION_SAMPLE_KEY``), the target chunks (``ACTION_CHUNK_KEY`` /
    ``TACTILE_CHUNK_KEY``) as trajectory and image beside them, and per-slot scalars.

    Args:
        target: a :class:`RerunLogger`, or a path for a new ``.rrd`` file.
        batch: the policy's output TensorDict ``[B]``.

    Keyword Args:
        step: the training step.
        max_samples: samples of the batch to log.
        state_normalizer / action_normalizer: what the batch was normalised with (None: raw
            units). Predicted dims the embodiment does not use are zeroed (a sample's unused dims
            are noise), as in :func:`ttp_rl.eval.pretrain.evaluate_pretraining`.
        **logger_kwargs: :class:`RerunLogger` options when ``target`` is a path.
    """
    if batch.batch_dims != 1:
        raise ValueError(f"log_predictions: expected a batch [B], got batch size {list(batch.batch_size)}")
    for key in (keys.ACTION_SAMPLE_KEY, keys.STATE_KEY, keys.EMBODIMENT_KEY):
        if batch.get(key, None) is None:
            raise KeyError(f"log_predictions: the batch has no {key!r} (run the policy on it first)")
    n = min(int(max_samples), batch.batch_size[0])
    batch = batch[:n]
    emb = batch.get(keys.EMBODIMENT_KEY)
    state = batch.get(keys.STATE_KEY).float()
    pred = batch.get(keys.ACTION_SAMPLE_KEY).float()
    true = batch.get(keys.ACTION_CHUNK_KEY, None)
    true = None if true is None else true.float()
    if action_normalizer is not None:
        pred = action_normalizer.denormalize(pred, emb)
        true = None if true is None else action_normalizer.denormalize(true, emb)
    if state_normalizer is not None:
        state = state_normalizer.denormalize(state, emb)
    batch = batch.cpu()  # the logger works on the host; masks below are CPU tensors
    emb, state, pred = emb.cpu(), state.cpu(), pred.cpu()
    true = None if true is None else true.cpu()
    instr = _strings(batch.get(keys.INSTRUCTION_KEY, None)) if keys.INSTRUCTION_KEY in batch.keys() else None
    get = {
        "images": keys.IMAGE_KEY, "tactile": keys.TACTILE_KEY,
        "tactile_available": keys.TACTILE_AVAILABLE_KEY, "pred_tactile": keys.TACTILE_SAMPLE_KEY,
        "target_tactile": keys.TACTILE_CHUNK_KEY,
    }  # fmt: skip
    logger, owned = _open(target, logger_kwargs)
    try:
        for i in range(n):
            name = embodiment_name(int(emb[i]))
            adapter = get_embodiment(name)
            used = adapter.action_mask() | adapter.state_mask()
            extra = {k: batch.get(key)[i] for k, key in get.items() if batch.get(key, None) is not None}
            logger.log_step(
                int(step),
                state=state[i] * adapter.state_mask(),
                state_mask=batch.get(keys.STATE_MASK_KEY)[i] if batch.get(keys.STATE_MASK_KEY, None) is not None else None,
                pred_action=pred[i] * used,
                target_action_chunk=None if true is None else true[i],
                action=None if true is None else true[i, 0],
                action_mask=adapter.action_mask(),
                instruction=instr[i] if isinstance(instr, list) else instr,
                embodiment=name,
                prefix=f"val/sample{i}",
                **extra,
            )
    finally:
        if owned:
            logger.close()
    return logger.path if owned else None
