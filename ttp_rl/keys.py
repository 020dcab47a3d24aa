"""The one table of ttp_rl's tensordict keys, extending :mod:`torchrl.data.vla`'s schema.

Every key the project reads or writes is defined here, once, with its shape and dtype. Modules,
losses, datasets and environments take these as keyword defaults (``set_keys`` / ``*_key=``
arguments), never as string literals of their own.

Shape letters used throughout the project:

- ``*B``: any batch shape (e.g. ``[B]``, or ``[B, T]`` for trajectories).
- ``V``: camera views; ``C, H, W``: image channels, height, width.
- ``K``: the prediction horizon (action and tactile chunk length; 32 in pre-training).
- ``L``: tactile history length (4), with temporal stride ``d`` (8 in pre-training).
- ``hands``: :data:`NUM_HANDS` = 2, ordered as :data:`HAND_NAMES` = ``("left", "right")``.
- :data:`ACTION_DIM` = 200 (the unified state/action space, paper Table "Semantic organization
  of the 200-dimensional action space"), :data:`NUM_TAXELS` = 351 (taxels per hand in the
  unified tactile space).

Layout of a training sample (the sampler writes it; the policy and the loss read it)::

    TensorDict(
        observation: TensorDict(
            image:                  uint8 [*B, V, 3, H, W]      # torchrl IMAGE_KEY
            state:                  float [*B, 200]             # torchrl STATE_KEY, unified s_t
            state_mask:             bool  [*B, 200]             # dims the embodiment uses
            tactile:                float [*B, hands, 351]      # o_t in [0, 1]
            tactile_available:      bool  [*B, hands]           # hand has a sensor
            tactile_history:        float [*B, L, hands, 351]   # [o_{t-d(L-1)}, ..., o_t]
            tactile_history_is_pad: bool  [*B, L]               # True before the episode start
            instruction_tokens:     long  [*B, T_l]             # byte-level tokens
            instruction_tokens_mask: bool [*B, T_l]             # True for real tokens
        ),
        language_instruction:       str (NonTensorData)          # torchrl INSTRUCTION_KEY
        embodiment_id:              long  [*B]
        episode:                    long  [*B]                  # dataset episode index
        frame:                      long  [*B]                  # t within the episode
        vla_action: TensorDict(
            chunk:     float [*B, K, 200]   # torchrl ACTION_CHUNK_KEY, A_t (flow target x1)
            mask:      bool  [*B, 200]      # dims the loss counts
            noise:     float [*B, K, 200]   # x0 ~ N(0, I)
            flow_time: float [*B]           # tau in [0, 1]; 0 = noise, 1 = data
            noisy:     float [*B, K, 200]   # x_tau = (1 - tau) x0 + tau x1
            velocity:  float [*B, K, 200]   # the action expert's prediction of u = x1 - x0
            sample:    float [*B, K, 200]   # the sampler's output chunk
        ),
        action_is_pad:              bool  [*B, K]               # torchrl ACTION_IS_PAD_KEY;
                                                                # True past the episode end
        vla_tactile: TensorDict(
            chunk:     float [*B, K, hands, 351]   # O_t^+ (flow target x1)
            noise:     float [*B, K, hands, 351]
            flow_time: float [*B]
            noisy:     float [*B, K, hands, 351]
            velocity:  float [*B, K, hands, 351]
            sample:    float [*B, K, hands, 351]
        ),
    )

``action_is_pad`` marks padded chunk steps for both modalities (the action and tactile chunks are
cut from the same frames). Pad masks are ``True`` where a step is padding, as in LeRobot and
torchrl; availability and dimension masks are ``True`` where data is real.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data.vla import (
    ACTION_CHUNK_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    IMAGE_KEY,
    INSTRUCTION_KEY,
    OBSERVATION_KEY,
    STATE_KEY,
    VLA_ACTION_KEY,
    validate_vla_tensordict,
)

__all__ = [
    "ACTION_DIM",
    "NUM_TAXELS",
    "NUM_HANDS",
    "HAND_NAMES",
    # torchrl's
    "OBSERVATION_KEY",
    "IMAGE_KEY",
    "STATE_KEY",
    "INSTRUCTION_KEY",
    "ACTION_KEY",
    "VLA_ACTION_KEY",
    "ACTION_CHUNK_KEY",
    "ACTION_IS_PAD_KEY",
    # ours
    "STATE_MASK_KEY",
    "TACTILE_KEY",
    "TACTILE_AVAILABLE_KEY",
    "TACTILE_HISTORY_KEY",
    "TACTILE_HISTORY_IS_PAD_KEY",
    "INSTRUCTION_TOKENS_KEY",
    "INSTRUCTION_TOKENS_MASK_KEY",
    "EMBODIMENT_KEY",
    "EPISODE_KEY",
    "FRAME_KEY",
    "ACTION_MASK_KEY",
    "ACTION_NOISE_KEY",
    "ACTION_FLOW_TIME_KEY",
    "ACTION_NOISY_KEY",
    "ACTION_VELOCITY_KEY",
    "ACTION_SAMPLE_KEY",
    "VLA_TACTILE_KEY",
    "TACTILE_CHUNK_KEY",
    "TACTILE_NOISE_KEY",
    "TACTILE_FLOW_TIME_KEY",
    "TACTILE_NOISY_KEY",
    "TACTILE_VELOCITY_KEY",
    "TACTILE_SAMPLE_KEY",
    "TACTILE_NATIVE_KEY",
    "TTP_KEY",
    "QUERY_IMAGE_KEY",
    "QUERY_TEXT_KEY",
    "QUERY_STATE_KEY",
    "QUERY_TACTILE_KEY",
    "QUERY_TOKENS_KEY",
    "QUERY_MASK_KEY",
    "CONTEXT_KEYS_KEY",
    "CONTEXT_VALUES_KEY",
    "CONTEXT_MASK_KEY",
    "ANSWER_FEATURES_KEY",
    "ANSWER_ANCHORS_KEY",
    "ANSWER_MASK_KEY",
    "GATE_KEY",
    "tactile_native_key",
    "ENV_INFO_KEY",
    "SUCCESS_KEY",
    "ACTION_CLIPPED_KEY",
    "ACTION_CLIP_COUNT_KEY",
    "ACTION_NONFINITE_KEY",
    "PHYSICS_UNSTABLE_KEY",
    "validate_ttp_tensordict",
]

#: Dimension of the unified state/action space (paper Table "Semantic organization ...").
ACTION_DIM: int = 200
#: Taxels per hand in the unified tactile space (UniTacHand's count; layout is ttp_rl's own).
NUM_TAXELS: int = 351
#: Hand order of every ``hands`` axis.
HAND_NAMES: tuple[str, str] = ("left", "right")
NUM_HANDS: int = len(HAND_NAMES)

# -- Observation ---------------------------------------------------------------------------
#: bool ``[*B, 200]``: True on the unified dims the embodiment's state uses.
STATE_MASK_KEY: NestedKey = (OBSERVATION_KEY, "state_mask")
#: float ``[*B, hands, 351]``: current unified tactile reading o_t, values in [0, 1].
TACTILE_KEY: NestedKey = (OBSERVATION_KEY, "tactile")
#: bool ``[*B, hands]``: True where the hand carries a sensor (False is "no data", never "no
#: contact").
TACTILE_AVAILABLE_KEY: NestedKey = (OBSERVATION_KEY, "tactile_available")
#: float ``[*B, L, hands, 351]``: strided history [o_{t-d(L-1)}, ..., o_{t-d}, o_t], oldest first.
TACTILE_HISTORY_KEY: NestedKey = (OBSERVATION_KEY, "tactile_history")
#: bool ``[*B, L]``: True for history entries that fall before the episode start.
TACTILE_HISTORY_IS_PAD_KEY: NestedKey = (OBSERVATION_KEY, "tactile_history_is_pad")
#: long ``[*B, T_l]``: tokenized instruction (ids of the model's tokenizer).
INSTRUCTION_TOKENS_KEY: NestedKey = (OBSERVATION_KEY, "instruction_tokens")
#: bool ``[*B, T_l]``: True on real (non-padding) instruction tokens.
INSTRUCTION_TOKENS_MASK_KEY: NestedKey = (OBSERVATION_KEY, "instruction_tokens_mask")
#: long ``[*B]``: index of the embodiment in :mod:`ttp_rl.spaces.embodiments`' registry.
EMBODIMENT_KEY: NestedKey = "embodiment_id"
#: long ``[*B]``: the sample's episode index in its dataset (torchrl's LeRobot key ``"episode"``).
EPISODE_KEY: NestedKey = "episode"
#: long ``[*B]``: the sample's frame index t within its episode (torchrl's LeRobot key ``"frame"``).
FRAME_KEY: NestedKey = "frame"

# -- Action modality (flow matching) ---------------------------------------------------------
#: bool ``[*B, 200]``: True on the unified action dims the loss counts.
ACTION_MASK_KEY: NestedKey = (VLA_ACTION_KEY, "mask")
#: float ``[*B, K, 200]``: x0 ~ N(0, I).
ACTION_NOISE_KEY: NestedKey = (VLA_ACTION_KEY, "noise")
#: float ``[*B]``: flow time tau; 0 is noise, 1 is data (the paper's convention).
ACTION_FLOW_TIME_KEY: NestedKey = (VLA_ACTION_KEY, "flow_time")
#: float ``[*B, K, 200]``: x_tau = (1 - tau) x0 + tau x1.
ACTION_NOISY_KEY: NestedKey = (VLA_ACTION_KEY, "noisy")
#: float ``[*B, K, 200]``: predicted velocity (target u = x1 - x0).
ACTION_VELOCITY_KEY: NestedKey = (VLA_ACTION_KEY, "velocity")
#: float ``[*B, K, 200]``: the chunk the sampler generated (unified, normalised space).
ACTION_SAMPLE_KEY: NestedKey = (VLA_ACTION_KEY, "sample")

# -- Tactile modality (flow matching) --------------------------------------------------------
#: Root of the tactile-prediction sub-tensordict.
VLA_TACTILE_KEY: NestedKey = "vla_tactile"
#: float ``[*B, K, hands, 351]``: future tactile O_t^+ = [o_t, ..., o_{t+K-1}] (flow target x1).
TACTILE_CHUNK_KEY: NestedKey = (VLA_TACTILE_KEY, "chunk")
#: float ``[*B, K, hands, 351]``: x0 ~ N(0, I).
TACTILE_NOISE_KEY: NestedKey = (VLA_TACTILE_KEY, "noise")
#: float ``[*B]``: the tactile modality's own flow time.
TACTILE_FLOW_TIME_KEY: NestedKey = (VLA_TACTILE_KEY, "flow_time")
#: float ``[*B, K, hands, 351]``: noisy tactile chunk.
TACTILE_NOISY_KEY: NestedKey = (VLA_TACTILE_KEY, "noisy")
#: float ``[*B, K, hands, 351]``: predicted tactile velocity.
TACTILE_VELOCITY_KEY: NestedKey = (VLA_TACTILE_KEY, "velocity")
#: float ``[*B, K, hands, 351]``: the sampler's predicted tactile chunk.
TACTILE_SAMPLE_KEY: NestedKey = (VLA_TACTILE_KEY, "sample")


# -- The model's intermediate values (ttp_rl.modules' components; flat batch ``B``) ------------
#: Root of the model's intermediate values, which its components pass on by these keys.
TTP_KEY: NestedKey = "ttp"
#: float ``[B, V P, W]``: image patch tokens (built-in understanding expert).
QUERY_IMAGE_KEY: NestedKey = (TTP_KEY, "query", "image")
#: float ``[B, T_l, W]``: instruction tokens embedded (built-in understanding expert).
QUERY_TEXT_KEY: NestedKey = (TTP_KEY, "query", "text")
#: float ``[B, 1, W]``: the state token.
QUERY_STATE_KEY: NestedKey = (TTP_KEY, "query", "state")
#: float ``[B, L, W]``: the tactile-history tokens, one per frame (both hands).
QUERY_TACTILE_KEY: NestedKey = (TTP_KEY, "query", "tactile")
#: float ``[B, N_q, W]``: the query S_Q, in the understanding expert's input order.
QUERY_TOKENS_KEY: NestedKey = (TTP_KEY, "query", "tokens")
#: bool ``[B, N_q]``: True on the query's real tokens.
QUERY_MASK_KEY: NestedKey = (TTP_KEY, "query", "mask")
#: float ``[B, depth, H_kv, N_q, D]``: the understanding expert's per-layer keys (the context the
#: experts attend to, cached once per chunk by the sampler).
CONTEXT_KEYS_KEY: NestedKey = (TTP_KEY, "context", "keys")
#: float ``[B, depth, H_kv, N_q, D]``: its per-layer values.
CONTEXT_VALUES_KEY: NestedKey = (TTP_KEY, "context", "values")
#: bool ``[B, N_q]``: the context's key mask.
CONTEXT_MASK_KEY: NestedKey = (TTP_KEY, "context", "mask")
#: float ``[B, E K, W_e]``: the experts' output features (action tokens, then tactile), before
#: the gate and the velocity heads.
ANSWER_FEATURES_KEY: NestedKey = (TTP_KEY, "answer", "features")
#: float ``[B, E, W_e]``: MPG's noise-free anchors, one per expert.
ANSWER_ANCHORS_KEY: NestedKey = (TTP_KEY, "answer", "anchors")
#: bool ``[B, E K]``: True on the answer's unpadded tokens.
ANSWER_MASK_KEY: NestedKey = (TTP_KEY, "answer", "mask")
#: float ``[B]``: MPG's reliability gate g.
GATE_KEY: NestedKey = (TTP_KEY, "gate")


# -- Environments (ttp_rl.envs) ---------------------------------------------------------------
#: Root of the sensors' native tactile readings, one entry per sensor uid, each in its own
#: shape, before projection into the unified 351 taxels (:func:`tactile_native_key`).
TACTILE_NATIVE_KEY: NestedKey = (OBSERVATION_KEY, "tactile_native")


def tactile_native_key(uid: str) -> NestedKey:
    """Key of sensor ``uid``'s native reading: e.g. ``"gel_pads"`` (gel-pad indentation, m)
    float ``[*B, P, H, W]``; ``"inspire_right"`` (cell pressures, raw counts) ``[*B, 1062]``."""
    return (*TACTILE_NATIVE_KEY, uid)


#: Root of an env's per-step diagnostics (task metrics, contact forces, fault flags).
ENV_INFO_KEY: NestedKey = "info"
#: bool ``[*B]``: the task's success test holds at this step.
SUCCESS_KEY: NestedKey = (ENV_INFO_KEY, "success")
#: bool ``[*B]``: the action was outside the embodiment's limits and was clipped.
ACTION_CLIPPED_KEY: NestedKey = (ENV_INFO_KEY, "action_clipped")
#: long ``[*B]``: clipped actions so far in the episode.
ACTION_CLIP_COUNT_KEY: NestedKey = (ENV_INFO_KEY, "action_clip_count")
#: bool ``[*B]``: the action was non-finite and was not sent (the robot held still).
ACTION_NONFINITE_KEY: NestedKey = (ENV_INFO_KEY, "action_nonfinite")
#: bool ``[*B]``: the simulator's state became non-finite; the episode was truncated.
PHYSICS_UNSTABLE_KEY: NestedKey = (ENV_INFO_KEY, "physics_unstable")


def _shape_issue(
    td: TensorDictBase, key: NestedKey, tail: tuple[int | None, ...], batch_ndim: int
) -> str | None:
    """Check that ``td[key]`` has shape ``[*B, *tail]`` (``None`` in ``tail`` matches any size)."""
    value = td.get(key)
    if not isinstance(value, torch.Tensor):
        return f"key {key!r}: expected a tensor, got {type(value).__name__}"
    shape = tuple(value.shape)
    want = len(tail) + batch_ndim
    ok = len(shape) == want and all(
        t is None or s == t for s, t in zip(shape[batch_ndim:], tail, strict=False)
    )
    if not ok:
        pretty = ", ".join("*" if t is None else str(t) for t in tail)
        return f"key {key!r}: expected shape [*B, {pretty}] with {batch_ndim} batch dim(s), got {list(shape)}"
    if value.is_floating_point() and not bool(torch.isfinite(value).all()):
        return f"key {key!r}: non-finite values (NaN or inf)"
    return None


def validate_ttp_tensordict(
    tensordict: TensorDictBase,
    *,
    require_action_chunk: bool = True,
    require_tactile_chunk: bool = True,
    require_instruction: bool = True,
    tactile_in_unit_range: bool = True,
    raise_on_error: bool = True,
) -> list[str]:
    """Validate a tensordict against ttp_rl's schema (on top of :func:`validate_vla_tensordict`).

    Checks presence, shape (``[*B, ...]`` with ``*B = tensordict.batch_size``), dtype class and
    finiteness of every ttp_rl key that is present, and the presence of the required ones.

    Args:
        tensordict: the sample or batch to check.

    Keyword Args:
        require_action_chunk: a missing ``("vla_action", "chunk")`` is an error.
        require_tactile_chunk: a missing ``("vla_tactile", "chunk")`` is an error.
        require_instruction: a missing instruction (raw or tokenized) is an error.
        tactile_in_unit_range: tactile values outside [0, 1] are an error (sensor readings);
            pass False for the paper's tactile proxy ``pad(s_t - a_{t-1})``, which is not.
        raise_on_error: raise ``ValueError`` listing every issue instead of returning them.

    Returns:
        The list of issues (empty when valid).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from ttp_rl import keys
        >>> td = TensorDict({keys.STATE_KEY: torch.zeros(2, 200),
        ...                  keys.TACTILE_KEY: torch.zeros(2, 2, 351)}, batch_size=[2])
        >>> keys.validate_ttp_tensordict(td, require_action_chunk=False,
        ...     require_tactile_chunk=False, require_instruction=False)
        []
    """
    nb = tensordict.batch_dims
    issues = validate_vla_tensordict(
        tensordict,
        require_instruction=False,
        require_action=False,
        raise_on_error=False,
    )
    hands, taxels, adim = NUM_HANDS, NUM_TAXELS, ACTION_DIM
    spec: dict[NestedKey, tuple[int | None, ...]] = {
        STATE_KEY: (adim,),
        STATE_MASK_KEY: (adim,),
        TACTILE_KEY: (hands, taxels),
        TACTILE_AVAILABLE_KEY: (hands,),
        TACTILE_HISTORY_KEY: (None, hands, taxels),
        TACTILE_HISTORY_IS_PAD_KEY: (None,),
        INSTRUCTION_TOKENS_KEY: (None,),
        INSTRUCTION_TOKENS_MASK_KEY: (None,),
        EMBODIMENT_KEY: (),
        ACTION_CHUNK_KEY: (None, adim),
        ACTION_MASK_KEY: (adim,),
        ACTION_IS_PAD_KEY: (None,),
        TACTILE_CHUNK_KEY: (None, hands, taxels),
    }
    present = set(tensordict.keys(include_nested=True, leaves_only=True))
    for key, tail in spec.items():
        if key in present or (isinstance(key, str) and (key,) in present):
            issue = _shape_issue(tensordict, key, tail, nb)
            if issue:
                issues.append(issue)
    if require_action_chunk and ACTION_CHUNK_KEY not in present:
        issues.append(f"missing action chunk at key {ACTION_CHUNK_KEY!r}")
    if require_tactile_chunk and TACTILE_CHUNK_KEY not in present:
        issues.append(f"missing tactile chunk at key {TACTILE_CHUNK_KEY!r}")
    if require_instruction and not (
        INSTRUCTION_TOKENS_KEY in present or INSTRUCTION_KEY in tensordict.keys()
    ):
        issues.append(
            f"missing instruction: neither {INSTRUCTION_KEY!r} nor {INSTRUCTION_TOKENS_KEY!r}"
        )
    # chunk lengths must agree across modalities and the pad mask
    lengths = {
        k: tensordict.get(k).shape[nb]
        for k in (ACTION_CHUNK_KEY, TACTILE_CHUNK_KEY, ACTION_IS_PAD_KEY)
        if k in present and tensordict.get(k).ndim > nb
    }
    if len(set(lengths.values())) > 1:
        issues.append(f"chunk lengths K disagree across keys: {lengths}")
    for key in (TACTILE_KEY, TACTILE_HISTORY_KEY, TACTILE_CHUNK_KEY) if tactile_in_unit_range else ():
        if key in present:
            value = tensordict.get(key)
            if value.is_floating_point() and value.numel() and bool(
                ((value < 0) | (value > 1)).any()
            ):
                issues.append(f"key {key!r}: tactile values outside [0, 1]")
    if issues and raise_on_error:
        raise ValueError("TensorDict does not follow ttp_rl's schema:\n  - " + "\n  - ".join(issues))
    return issues
