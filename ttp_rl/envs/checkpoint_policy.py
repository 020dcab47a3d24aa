"""A post-trained TTP policy rebuilt from its checkpoint alone (no recipe config).

``recipes/posttrain.py`` ends with a checkpoint (:mod:`ttp_rl.train.checkpoint`, safetensors +
JSON, nothing pickled) under ``<run_dir>/checkpoints/step_<N>/`` holding everything its env
actor needs:

- ``model.safetensors``: the policy's weights;
- ``extra.safetensors``: the normalisers' statistics, ``normalizer.state.<buffer>`` and
  ``normalizer.action.<buffer>`` (:class:`~ttp_rl.spaces.Normalizer` buffers ``[E, 200]``);
- ``state.json`` ``state.extra_state``: ``ttp_config`` (the :class:`~ttp_rl.modules.TTPConfig`)
  and :data:`ACTOR_STATE_KEY` (:func:`actor_state`): the task and embodiment it was trained on,
  whether it sees touch, its replan interval, its delta dims, and the keyword arguments of
  :func:`~ttp_rl.envs.transforms.make_tactile_env` it was evaluated with (history length /
  stride, ``obs_mode="rgb"`` at the model's image size, ``image_every``, episode length, the
  task's own keyword arguments).

:func:`load_checkpoint_policy` reads one (a run directory, its ``checkpoints/`` folder, one
``step_<N>`` folder or a file in it) into a :class:`CheckpointPolicy`, whose
:meth:`~CheckpointPolicy.make_actor` is the env actor post-training evaluated
(:func:`ttp_rl.envs.actor.make_env_actor`; a tactile-blind checkpoint gets
:func:`~ttp_rl.envs.actor.mask_tactile` on its input). :func:`checkpoint_policy_state` reads and
checks the metadata only (no tensors). Missing files or keys raise
:class:`~ttp_rl.train.checkpoint.CheckpointError` naming the file and the key.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

__all__ = ["ACTOR_STATE_KEY", "actor_state", "normalizer_tensors", "resolve_checkpoint",
           "checkpoint_policy_state", "CheckpointPolicy", "load_checkpoint_policy"]

#: the ``extra_state`` entry holding the env actor's settings (:func:`actor_state`).
ACTOR_STATE_KEY = "env_actor"
_ACTOR_FIELDS = ("task", "embodiment", "tactile", "replan_interval", "delta_dims", "env_kwargs")
_NORMALIZERS = ("state", "action")


def actor_state(*, task: str, embodiment: str, tactile: bool, replan_interval: int | None,
                delta_dims: torch.Tensor, env_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON-able :data:`ACTOR_STATE_KEY` entry of a post-training checkpoint.

    Keyword Args:
        task: the task's name (:attr:`~ttp_rl.envs.task_spec.TaskSpec.name`).
        embodiment: its embodiment's name.
        tactile: False for the tactile-blind variant.
        replan_interval: env steps between policy queries (``None``: the whole chunk).
        delta_dims: bool ``[200]``: the unified dims learnt relative to the state.
        env_kwargs: keyword arguments of :func:`~ttp_rl.envs.transforms.make_tactile_env`
            (JSON-able).
    """
    dims = torch.as_tensor(delta_dims, dtype=torch.bool).reshape(-1)
    return {"task": str(task), "embodiment": str(embodiment), "tactile": bool(tactile),
            "replan_interval": None if replan_interval is None else int(replan_interval),
            "delta_dims": torch.nonzero(dims).reshape(-1).tolist(),
            "env_kwargs": dict(env_kwargs)}


def normalizer_tensors(*, state_normalizer, action_normalizer) -> dict[str, torch.Tensor]:
    """The normalisers' buffers as a checkpoint's extra tensors (``normalizer.<name>.<buffer>``)."""
    out = {}
    for name, norm in (("state", state_normalizer), ("action", action_normalizer)):
        out.update({f"normalizer.{name}.{k}": v for k, v in norm.state_dict().items()})
    return out


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """A run directory, its ``checkpoints/`` folder, a ``step_<N>`` folder or a file in one ->
    what :func:`ttp_rl.train.checkpoint.load_checkpoint` reads (``FileNotFoundError`` naming
    ``path`` when it does not exist)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    if p.is_file():  # model.safetensors / state.json / ... of one checkpoint folder
        p = p.parent
    if (p / "checkpoints").is_dir():  # a run directory
        p = p / "checkpoints"
    return p


def checkpoint_policy_state(path: str | os.PathLike) -> tuple[Path, dict[str, Any]]:
    """``(checkpoint folder, extra_state)`` of a policy checkpoint, its metadata checked
    (:class:`~ttp_rl.train.checkpoint.CheckpointError` naming the file and the missing key)."""
    from ttp_rl.train.checkpoint import CheckpointError, checkpoint_state, latest_checkpoint

    folder = resolve_checkpoint(path)
    if (folder / "latest").exists():  # a checkpoints/ root: its newest checkpoint
        folder = latest_checkpoint(folder)
    where = folder / "state.json"
    extra = checkpoint_state(folder).get("extra_state")
    if not isinstance(extra, Mapping):
        raise CheckpointError(f"{where}: no 'state.extra_state' (not a policy checkpoint)")
    for key in ("ttp_config", ACTOR_STATE_KEY):
        if key not in extra:
            raise CheckpointError(
                f"{where}: no 'extra_state.{key}' (not a post-training checkpoint written by "
                "recipes/posttrain.py with ttp_rl.envs.checkpoint_policy.actor_state)")
    missing = [k for k in _ACTOR_FIELDS if k not in extra[ACTOR_STATE_KEY]]
    if missing:
        raise CheckpointError(f"{where}: 'extra_state.{ACTOR_STATE_KEY}' lacks {missing}")
    return folder, dict(extra)


@dataclass
class CheckpointPolicy:
    """A post-trained policy and what its env actor needs (:func:`load_checkpoint_policy`).

    Attributes:
        path: the checkpoint folder read.
        step: its training step.
        config: the :class:`~ttp_rl.modules.TTPConfig`.
        policy: the :class:`~ttp_rl.modules.TTPPolicy`, in eval mode.
        state_normalizer, action_normalizer: :class:`~ttp_rl.spaces.Normalizer` s ``[E, 200]``.
        task, embodiment: what it was trained on (names).
        tactile: False for the tactile-blind variant.
        replan_interval: env steps between queries (``None``: open loop over the chunk).
        delta_dims: bool ``[200]``.
        env_kwargs: keyword arguments of :func:`~ttp_rl.envs.transforms.make_tactile_env`.
    """

    path: Path
    step: int
    config: Any
    policy: torch.nn.Module
    state_normalizer: torch.nn.Module
    action_normalizer: torch.nn.Module
    task: str
    embodiment: str
    tactile: bool
    replan_interval: int | None
    delta_dims: torch.Tensor
    env_kwargs: dict[str, Any]

    def make_actor(self, *, autocast_dtype: torch.dtype | None = None):
        """The env actor (:func:`ttp_rl.envs.actor.make_env_actor`) writing ``"action"``
        ``[*B, 200]`` one step at a time; ``autocast_dtype``: CPU autocast of the sampling."""
        from ttp_rl.envs.actor import make_env_actor

        return make_env_actor(self.policy, state_normalizer=self.state_normalizer,
                              action_normalizer=self.action_normalizer, tactile=self.tactile,
                              delta_dims=self.delta_dims, chunk=self.config.chunk,
                              replan_interval=self.replan_interval,
                              autocast_dtype=autocast_dtype)

    def check_task(self, spec) -> None:
        """Raise ``ValueError`` naming both when ``spec`` (a TaskSpec) is not the task / the
        embodiment this policy was trained on."""
        if spec.name != self.task or spec.embodiment != self.embodiment:
            raise ValueError(f"{self.path}: the policy was post-trained on task {self.task!r} "
                             f"(embodiment {self.embodiment!r}), not on task {spec.name!r} "
                             f"(embodiment {spec.embodiment!r})")


def _normalizer(extra: Mapping[str, torch.Tensor], name: str, where: Path):
    from ttp_rl.spaces import NORMALIZER_MODES, Normalizer
    from ttp_rl.train.checkpoint import CheckpointError

    prefix = f"normalizer.{name}."
    state = {k[len(prefix):]: v for k, v in extra.items() if k.startswith(prefix)}
    need = ("offset", "scale", "mask", "fitted", "mode_code")
    missing = [f"{prefix}{k}" for k in need if k not in state]
    if missing:
        raise CheckpointError(f"{where / 'extra.safetensors'}: no tensors {missing}")
    e, d = state["offset"].shape
    norm = Normalizer(num_embodiments=e, dim=d, mode=NORMALIZER_MODES[int(state["mode_code"])])
    norm.load_state_dict(state)
    return norm


def load_checkpoint_policy(path: str | os.PathLike, *,
                           device: torch.device | str = "cpu") -> CheckpointPolicy:
    """The post-trained policy of a checkpoint (see the module docstring for ``path``).

    Raises ``FileNotFoundError`` for a missing path and
    :class:`~ttp_rl.train.checkpoint.CheckpointError` naming the file and the key for a
    checkpoint without the metadata, the normalisers or weights that fit its config.
    """
    from ttp_rl.modules import make_ttp_policy
    from ttp_rl.train.checkpoint import CheckpointError, load_checkpoint
    from ttp_rl.train.pretrained import checkpoint_model_config

    folder, extra_state = checkpoint_policy_state(path)
    ck = load_checkpoint(folder)
    where = ck.path / "state.json"
    config = checkpoint_model_config(extra_state, where=str(where))
    actor = extra_state[ACTOR_STATE_KEY]
    env_kwargs = dict(actor["env_kwargs"])
    if env_kwargs.get("history_length", config.history) != config.history:
        raise CheckpointError(f"{where}: env_kwargs.history_length="
                              f"{env_kwargs['history_length']!r} differs from the model's "
                              f"history={config.history!r}")
    norms = {name: _normalizer(ck.extra, name, ck.path) for name in _NORMALIZERS}
    policy = make_ttp_policy(config)
    from ttp_rl.modules.legacy import upgrade_state_dict

    try:
        policy.load_state_dict(upgrade_state_dict(ck.model))
    except RuntimeError as err:
        raise CheckpointError(f"{ck.path / 'model.safetensors'}: the weights do not fit the "
                              f"checkpoint's ttp_config ({err})") from err
    policy.to(device).eval()
    dims = torch.zeros(norms["action"].dim, dtype=torch.bool)
    dims[torch.as_tensor(actor["delta_dims"], dtype=torch.long)] = True
    return CheckpointPolicy(path=ck.path, step=ck.step, config=config, policy=policy,
                            state_normalizer=norms["state"].to(device),
                            action_normalizer=norms["action"].to(device), task=actor["task"],
                            embodiment=actor["embodiment"], tactile=bool(actor["tactile"]),
                            replan_interval=actor["replan_interval"], delta_dims=dims,
                            env_kwargs=env_kwargs)
