"""A ``step_mdp`` specialised to :class:`~ttp_rl.envs.ManiSkillTactileEnv`'s output layout.

TorchRL's generic ``step_mdp`` walks and copies every key twice per step, about a third of a
ManiSkill step here; this one builds the same result directly and falls back to the generic one
for any layout it does not recognise. It relies on tensordict 0.14's ``TensorDict._tensordict`` /
``_new_unsafe`` (pinned in pyproject).
"""

from __future__ import annotations

from tensordict import TensorDict, TensorDictBase, is_tensor_collection
from torchrl.data import Composite
from torchrl.envs.utils import _StepMDP

__all__ = ["OwnLayoutStepMDP"]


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
        nxt = tensordict.get("next", None) if type(tensordict) is TensorDict else None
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
            out[k] = TensorDict._new_unsafe(
                dict(value._tensordict), batch_size=value.batch_size, device=value.device
            )
        return TensorDict._new_unsafe(
            out, batch_size=tensordict.batch_size, device=tensordict.device
        )
