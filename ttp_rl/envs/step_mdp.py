"""TorchRL's per-step machinery specialised to :class:`~ttp_rl.envs.ManiSkillTactileEnv`'s layout.

Used only with ``ManiSkillTactileEnv(fast_step=True)`` (off by default: the env then uses
TorchRL's and tensordict's public API); tests compare the two paths step by step.

TorchRL's generic ``step_mdp`` walks and copies every key twice per step, about a third of a
ManiSkill step here; :class:`OwnLayoutStepMDP` builds the same result directly. Likewise
:func:`own_layout_step` and :func:`own_layout_any_done` do the common case of ``EnvBase.step``
/ ``any_done`` directly. Each falls back to TorchRL's generic code for any layout it does not
recognise. They rely on tensordict 0.14's ``TensorDict._tensordict`` / ``_new_unsafe`` /
``_set_str`` (pinned in pyproject); :func:`new_tensordict` on the four attributes
``_new_unsafe`` sets, checked at import (else it calls ``_new_unsafe``).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase, is_tensor_collection
from torchrl.data import Composite
from torchrl.envs.utils import _StepMDP

__all__ = [
    "OwnLayoutStepMDP",
    "new_tensordict",
    "public_tensordict",
    "own_layout_any_done",
    "own_layout_get",
    "own_layout_step",
]


#: the attributes ``TensorDict._new_unsafe`` gives a TensorDict without a device
_TD_ATTRS = ("_device", "_tensordict", "_batch_size", "_td_dim_names")
_DIRECT = set(vars(TensorDict._new_unsafe({}, batch_size=torch.Size([])))) == set(_TD_ATTRS)


def new_tensordict(source: dict, batch_size: torch.Size, device: torch.device | None):
    """``TensorDict._new_unsafe(source, batch_size=batch_size, device=device)`` of a ``source``
    holding tensors and tensor collections (no plain dicts; ``device`` a ``torch.device`` or
    None), which becomes the TensorDict's own dict: pass a new one.

    The same TensorDict, built directly: ``_new_unsafe``'s checks (``torch.compile``, kwargs,
    nested dicts, the device's conversion, MPS availability), made per call, cost ~10x the
    build itself, on every one of the ~6 TensorDicts of a step.
    """
    if not _DIRECT or torch.compiler.is_compiling():
        return TensorDict._new_unsafe(source, batch_size=batch_size, device=device)
    td = object.__new__(TensorDict)
    td._device = device
    td._tensordict = source
    td._batch_size = batch_size
    td._td_dim_names = None
    return td


def public_tensordict(source: dict, batch_size: torch.Size, device: torch.device | None):
    """``TensorDict(source, batch_size=batch_size, device=device)``: :func:`new_tensordict`'s
    result through tensordict's public constructor (the env's default path)."""
    return TensorDict(source, batch_size=batch_size, device=device)


def own_layout_step(env, tensordict: TensorDictBase) -> TensorDictBase | None:
    """``EnvBase.step``'s common case, or ``None`` where TorchRL's own must run.

    A ``TensorDict`` with the env's batch size and device, no partial-step (``"_step"``) or
    preset ``"next"`` entry and no lock gets ``"next"`` = ``env._step(tensordict)``, set without
    re-validating it (the env makes it with that batch size and device, and its
    ``_step_proc_data`` finds nothing to complete): what TorchRL's does then. With
    ``run_type_checks`` TorchRL's runs.
    """
    if (
        type(tensordict) is not TensorDict
        or env.run_type_checks
        or tensordict.batch_size != env.batch_size
        or tensordict.device != env.device
        or tensordict.is_locked
        or "_step" in tensordict._tensordict
        or "next" in tensordict._tensordict
    ):
        return None
    tensordict._set_str("next", env._step(tensordict), inplace=False, validated=True)
    return tensordict


def own_layout_get(tensordict: TensorDictBase, key: str) -> torch.Tensor:
    """``tensordict.get(key)`` of a root tensor entry, read from a ``TensorDict``'s own dict
    (without ``get``'s key handling) where it is one."""
    value = tensordict._tensordict.get(key) if type(tensordict) is TensorDict else None
    return value if type(value) is torch.Tensor else tensordict.get(key)


def own_layout_any_done(tensordict: TensorDictBase) -> bool | None:
    """``EnvBase.any_done`` for a root ``"done"`` bool CPU flag (read directly; writes
    ``"_reset"`` when done), or ``None`` where TorchRL's own must run."""
    done = tensordict._get_str("done", None) if type(tensordict) is TensorDict else None
    if type(done) is not torch.Tensor or done.dtype is not torch.bool or not done.is_cpu:
        return None
    if not (bool(done) if done.numel() == 1 else np.logical_or.reduce(done.numpy(), axis=None)):
        return False
    tensordict._set_str("_reset", done.clone(), validated=True, inplace=False)
    return True


class OwnLayoutStepMDP:
    """TorchRL's ``step_mdp`` (``keep_other=True``, the action kept: what ``EnvBase`` uses),
    specialised to the layout this env's ``_step`` writes; any other layout goes to TorchRL's
    generic ``_StepMDP``.

    The generic one walks every key of the root and of ``"next"`` in two passes and copies each
    nested TensorDict and NonTensorData twice: about a third of a ManiSkill step here. The result
    is the same: the root's other entries are kept (nested ones shallow-copied), the observation
    entries and done flags come from ``"next"``, the nested ``observation`` / ``info`` in new
    containers holding the same tensors. One difference: the instruction's NonTensorData, which
    the env never mutates (one object serves every step), is shared rather than cloned.

    Args:
        env: a :class:`~ttp_rl.envs.ManiSkillTactileEnv` (its specs fix the layout).
    """

    def __init__(self, env) -> None:
        self.generic = _StepMDP(env, exclude_action=False)
        obs = env.observation_spec
        self.nested = {k: frozenset(v.keys()) for k, v in obs.items() if isinstance(v, Composite)}
        done = [k for k in env.done_keys if isinstance(k, str)]
        reward = [k for k in env.reward_keys if isinstance(k, str)]
        self.flat = tuple(k for k in obs.keys() if k not in self.nested) + tuple(done)
        self.simple = len(done) == len(env.done_keys) and len(reward) == len(env.reward_keys)
        self.next_keys = frozenset(self.nested) | frozenset(self.flat) | frozenset(reward)
        self.replaced = frozenset(self.nested) | frozenset(self.flat)
        self.dropped = frozenset(("next", "_reset", *done, *reward))

    def _own_layout(self, root: dict, nxt: dict) -> bool:
        if not self.simple or nxt.keys() != self.next_keys:
            return False
        for k, names in self.nested.items():
            value, old = nxt[k], root.get(k)
            if type(value) is not TensorDict or value._tensordict.keys() != names:
                return False
            # entries the root's copy holds beyond the specs' would have to be kept: generic
            if old is not None and (
                type(old) is not TensorDict or not old._tensordict.keys() <= names
            ):
                return False
        return True

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        nxt = tensordict._tensordict.get("next") if type(tensordict) is TensorDict else None
        if type(nxt) is not TensorDict:
            return self.generic(tensordict)
        root, src = tensordict._tensordict, nxt._tensordict
        if not self._own_layout(root, src):
            return self.generic(tensordict)
        out = {
            k: v.copy() if is_tensor_collection(v) else v
            for k, v in root.items()
            if k not in self.dropped and k not in self.replaced
        }
        for k in self.flat:
            out[k] = src[k]
        for k in self.nested:
            value = src[k]
            out[k] = new_tensordict(dict(value._tensordict), value.batch_size, value.device)
        return new_tensordict(out, tensordict.batch_size, tensordict.device)
