"""Validation of a pre-training run: predicted hand motion and predicted touch vs. the truth.

For every validation sample of the human-hand embodiment (``"human_mano"``) the policy samples an
action chunk ``[K, 200]`` and a tactile chunk ``[K, hands, 351]``. The chunks are mapped back to
the data's units (the normaliser's inverse), decoded into MANO parameters per hand (wrist
translation, wrist orientation, beta, theta) through the embodiment adapter, and posed with the
hand model. Per (sample, chunk step, active hand) on the valid steps (``action_is_pad`` False):

- ``mpjpe`` / ``pa_mpjpe`` (mm) and ``mpjae`` / ``pa_mpjae`` (rad): :mod:`ttp_rl.eval.motion`'s
  definitions over the 21 keypoints and the joints' rotations. Predicted chunks use the STATE's
  beta (shape is state-only in the paper's action space).
- ``mpjpe_hold``: the MPJPE of holding the current hand pose (the state ``s_t``) for the whole
  chunk, the "standing still" baseline the model must beat.
- ``tactile_error``: mean absolute error, in the data's [0, 1] units, between the sampled tactile
  chunk and the true future readings, over valid steps and hands with a sensor. The sample is an
  unconstrained flow output; it is projected onto the readings' range [0, 1] before scoring (the
  raw sample stays in the policy's output tensordict);
  ``tactile_error_last_reading``: the same for repeating the last observed reading ``o_t``.
  (``tactile_error`` is absent when the policy has no tactile expert: the "w/o tac-pred" ablation.)

A hand counts as active in a sample when its ``*_theta`` slot is in the sample's action mask.

The scored forecast. The policy is a sampler: each call draws one chunk from its predictive
distribution. With ``num_samples = N > 1`` every metric scores the element-wise median of N
samples (of the normalised chunk, then decoded; of the touch on [0, 1]): the median is the point
forecast that minimises the expected absolute error (Gneiting, "Making and evaluating point
forecasts", JASA 2011), and a robust centre for the keypoint and angle errors.
``tactile_error_one_sample`` keeps the error of the first sample alone. Why not score one sample:
the readings are nearly binary, and where a taxel flips with probability ``p < 1/2`` a calibrated
sample errs ``2 p (1 - p)`` on average while "no flip" (the last reading) errs ``p``, so a single
sample of even a perfect model scores worse than repeating the last reading; the median of
calibrated samples predicts the flip only where ``p > 1/2`` and never scores worse.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from tensordict import TensorDictBase
from torch import nn

from ttp_rl import keys
from ttp_rl.eval import motion
from ttp_rl.hand.model import HandModel
from ttp_rl.progress import Progress
from ttp_rl.spaces.action import slot
from ttp_rl.spaces.delta import delta_dims, from_delta
from ttp_rl.spaces.embodiments import embodiment_id, get_embodiment
from ttp_rl.spaces.normalizer import Normalizer

__all__ = ["HUMAN_EMBODIMENT", "METRIC_NAMES", "decode_human_hands", "evaluate_pretraining"]

HUMAN_EMBODIMENT = "human_mano"
#: every metric this module computes (the order of the distributed all-reduce)
METRIC_NAMES = ("mpjpe", "mpjpe_hold", "pa_mpjpe", "mpjae", "pa_mpjae", "tactile_error",
                "tactile_error_one_sample", "tactile_error_last_reading")
_SIDES = {"right": ("eef_position", "eef_rotation", "right_theta"),
          "left": ("left_eef_position", "left_eef_rotation", "left_theta")}
_BETA = {"right": "right_beta", "left": "left_beta"}


def decode_human_hands(
    unified: torch.Tensor, state: torch.Tensor, hands: dict[str, HandModel]
) -> dict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Pose each hand of a unified human chunk ``[*B, K, 200]`` (betas from ``state [*B, 200]``).

    Returns ``{side: (keypoints [*B, K, 21, 3], global_rot [*B, K, 16, 3, 3],
    local_rot [*B, K, 15, 3, 3])}``; local rotations are ``R_parent^T R_joint``.
    """
    out = {}
    for side, (pos, rot, theta) in _SIDES.items():
        if side not in hands:
            continue
        model = hands[side]
        betas = state[..., slot(_BETA[side])].unsqueeze(-2).expand(*unified.shape[:-1], 10)
        posed = model(betas=betas, hand_pose=unified[..., slot(theta)],
                      global_orient=unified[..., slot(rot)], transl=unified[..., slot(pos)])
        R = posed.joint_transforms[..., :3, :3]  # [*B, K, 16, 3, 3]
        parents = torch.as_tensor(model._parents[1:], device=R.device)
        local = R[..., parents, :, :].transpose(-1, -2) @ R[..., 1:, :, :]  # [*B, K, 15, 3, 3]
        out[side] = (posed.joints, R, local)
    return out


@torch.no_grad()
def evaluate_pretraining(
    *,
    policy: nn.Module,
    batches: Iterable[TensorDictBase],
    state_normalizer: Normalizer | None,
    action_normalizer: Normalizer | None,
    hands: dict[str, HandModel],
    max_batches: int | None = None,
    delta_actions: bool = False,
    num_samples: int = 1,
    progress: str | None = "validation",
    rank: int = 0,
    world_size: int = 1,
) -> dict[str, float]:
    """Run the policy on validation batches and return the metrics of the module docstring.

    Keyword Args:
        policy: writes ``ACTION_SAMPLE_KEY [*B, K, 200]`` and ``TACTILE_SAMPLE_KEY
            [*B, K, hands, 351]`` given a batch (e.g. :func:`ttp_rl.modules.make_ttp_policy`).
        batches: validation batches in the training sample layout (:mod:`ttp_rl.keys`).
        state_normalizer / action_normalizer: the normalisers the batches were normalised
            with (None: the batches are in raw units).
        hands: ``{"right": HandModel, "left": HandModel}`` (the sides to evaluate).
        max_batches: stop after this many batches.
        delta_actions: the batches' chunks are relative to the state
            (:mod:`ttp_rl.spaces.delta`); they are made absolute before scoring.
        num_samples: samples N drawn per validation sample; the scored forecast is their
            element-wise median (see the module docstring). 1: the single sample itself.
        progress: what the progress report calls this run (:class:`ttp_rl.progress.Progress`,
            one step per batch); None: no report.
        rank / world_size: under ``torch.distributed``, this rank scores batches ``i`` with
            ``i % world_size == rank`` (of the first ``max_batches``) and the sums and counts
            are all-reduced, so every rank returns the same metrics of all the batches and no
            rank idles at a collective while another validates. Every rank must call it.
    """
    if not (isinstance(num_samples, int) and num_samples >= 1):
        raise ValueError(f"evaluate_pretraining: num_samples must be an int >= 1, got {num_samples!r}")
    human = embodiment_id(HUMAN_EMBODIMENT)
    adapter = get_embodiment(HUMAN_EMBODIMENT)
    sums: dict[str, torch.Tensor] = {}
    counts: dict[str, torch.Tensor] = {}

    def add(name: str, values: torch.Tensor, valid: torch.Tensor) -> None:
        w = valid.to(values.dtype)
        sums[name] = sums.get(name, 0.0) + (values * w).sum()
        counts[name] = counts.get(name, 0.0) + w.sum()

    try:
        total = len(batches)  # type: ignore[arg-type]
    except TypeError:  # an iterable without a length
        total = None
    if max_batches is not None:
        total = max_batches if total is None else min(total, max_batches)
    bar = Progress(progress or "validation", total=total, unit="batch",
                   mode=None if progress else "off")
    with bar:
        for i, batch in enumerate(batches):
            if max_batches is not None and i >= max_batches:
                break
            if i % world_size != rank:  # another rank's share
                continue
            is_human = batch.get(keys.EMBODIMENT_KEY) == human  # [B]
            if not bool(is_human.any()):
                continue
            batch = batch[is_human]
            # N calls, not one on the batch repeated N times: that is slower on a CPU (memory-bound)
            outs = [policy(batch.clone(False)) for _ in range(num_samples)]
            bar.update(1)
            has_tac = keys.TACTILE_SAMPLE_KEY in outs[0].keys(include_nested=True)  # absent w/o tac-pred
            emb = batch.get(keys.EMBODIMENT_KEY)
            pred = _median([o.get(keys.ACTION_SAMPLE_KEY) for o in outs])  # [B, K, 200]
            true = batch.get(keys.ACTION_CHUNK_KEY).float()
            state = batch.get(keys.STATE_KEY).float()
            if action_normalizer is not None:
                pred = action_normalizer.denormalize(pred, emb)
                true = action_normalizer.denormalize(true, emb)
            if state_normalizer is not None:
                state = state_normalizer.denormalize(state, emb)
            if delta_actions:
                dims = delta_dims(batch.get(keys.ACTION_MASK_KEY), batch.get(keys.STATE_MASK_KEY))
                pred, true = from_delta(pred, state, dims), from_delta(true, state, dims)
            # unused dims carry noise in a sample: keep only the embodiment's own dims
            amask = adapter.action_mask(device=pred.device) | adapter.state_mask(device=pred.device)
            pred = pred * amask
            hold = state[:, None, :].expand_as(true)  # [B, K, 200]: the current pose, held
            valid = ~batch.get(keys.ACTION_IS_PAD_KEY)  # [B, K]
            action_mask = batch.get(keys.ACTION_MASK_KEY)
            poses = {name: decode_human_hands(x, state, hands) for name, x in
                     (("pred", pred), ("true", true), ("hold", hold))}
            for side in poses["true"]:
                active = action_mask[:, slot(_SIDES[side][2])].all(-1)  # [B]
                v = valid & active[:, None]  # [B, K]
                kp_p, gr_p, lr_p = poses["pred"][side]
                kp_t, gr_t, lr_t = poses["true"][side]
                kp_h = poses["hold"][side][0]
                err = torch.linalg.vector_norm(kp_p - kp_t, dim=-1).mean(-1) * 1000.0  # [B, K] mm
                add("mpjpe", err, v)
                add("mpjpe_hold", torch.linalg.vector_norm(kp_h - kp_t, dim=-1).mean(-1) * 1000.0, v)
                aligned, _, r_align, _ = motion.procrustes_align(kp_p.double(), kp_t.double())
                add("pa_mpjpe", torch.linalg.vector_norm(aligned - kp_t.double(), dim=-1).mean(-1)
                    .float() * 1000.0, v)
                add("mpjae", motion.geodesic_angle(lr_p, lr_t).mean(-1), v)
                add("pa_mpjae", motion.geodesic_angle(r_align.float()[..., None, :, :] @ gr_p, gr_t)
                    .mean(-1), v)
            # touch
            tac_true = batch.get(keys.TACTILE_CHUNK_KEY).float()
            last = batch.get(keys.TACTILE_KEY).float()[:, None].expand_as(tac_true)
            avail = batch.get(keys.TACTILE_AVAILABLE_KEY)  # [B, hands]
            tv = (valid[:, :, None] & avail[:, None, :])  # [B, K, hands]
            if has_tac:
                # readings live in [0, 1]: the prediction is projected onto that range to be scored
                samples = [o.get(keys.TACTILE_SAMPLE_KEY).float().clamp(0.0, 1.0) for o in outs]
                tac_pred = _median(samples)  # [B, K, h, 351]
                add("tactile_error", (tac_pred - tac_true).abs().mean(-1), tv)
                add("tactile_error_one_sample", (samples[0] - tac_true).abs().mean(-1), tv)
            add("tactile_error_last_reading", (last - tac_true).abs().mean(-1), tv)
    if world_size > 1:  # every rank: the same names in the same order, then one all-reduce
        import torch.distributed as dist

        names = METRIC_NAMES  # a metric no rank saw (no tactile expert) has count 0: dropped
        ref = next(iter(policy.parameters()))
        flat = torch.tensor([[float(sums.get(n, 0.0)), float(counts.get(n, 0.0))] for n in names],
                            dtype=torch.float64, device=ref.device)  # [metrics, 2]
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        sums = {n: flat[j, 0] for j, n in enumerate(names) if flat[j, 1] > 0}
        counts = {n: flat[j, 1] for j, n in enumerate(names) if flat[j, 1] > 0}
    if not sums:
        raise ValueError(f"no validation sample of embodiment {HUMAN_EMBODIMENT!r} was seen")
    return {k: float(sums[k] / counts[k]) for k in sums}


def _median(samples: list[torch.Tensor]) -> torch.Tensor:
    """Element-wise median of N same-shaped samples ``[*S]`` -> ``[*S]``, float32; the lower of
    the two middle values for an even N, as :func:`torch.median`."""
    if len(samples) == 1:
        return samples[0].float()
    return torch.stack(samples).float().median(dim=0).values  # [N, *S] -> [*S]
