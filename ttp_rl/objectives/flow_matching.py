"""TTP's flow-matching objective for the action chunk and the future tactile chunk.

Paper, Section "Large Scale Tactile Pre-Training": for each modality ``m`` in {act, tac},
``x0 ~ N(0, I)``, its own flow time ``tau_m``, ``x_tau = (1 - tau) x0 + tau x1`` and the target
velocity ``u = x1 - x0`` (``tau = 0`` is noise, ``tau = 1`` is data). The total loss is
``lambda_act L_act + lambda_tac L_tac``, each a masked mean squared error.

Tactile flow space: tactile data lie in [0, 1]; the tactile flow runs on ``x1 = 2 o - 1`` in
[-1, 1] (:func:`tactile_to_flow`), so standard-normal noise has the data's scale. The tensordict
keeps the chunk in data units (``("vla_tactile", "chunk")``) while the noise, the noisy chunk and
the velocity (``noise`` / ``noisy`` / ``velocity``) are in flow space; the sampler maps its result
back with :func:`tactile_from_flow`.

Residual touch (``tactile_residual=True``, ttp_rl's default, ``TTPConfig.tactile_residual``): the
tactile flow runs on the change from the last observed reading ``o_t`` (the tactile history's
newest frame), ``x1 = 2 (O^+ - o_t)``, the way openpi's DeltaActions makes action chunks relative
to the state. The paper's ``x1`` is the future readings themselves (``tactile_residual=False``).
Touch mostly persists over a chunk, and in the residual space "no change" is the all-zeros
chunk, which the velocity heads' skip alone can produce (:mod:`ttp_rl.modules.experts`); the
experts then only learn the changes. In the absolute space every persisting taxel has to be
carried through the tactile expert's tokens.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule

from ttp_rl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_FLOW_TIME_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_MASK_KEY,
    ACTION_NOISE_KEY,
    ACTION_NOISY_KEY,
    ACTION_VELOCITY_KEY,
    TACTILE_AVAILABLE_KEY,
    TACTILE_CHUNK_KEY,
    TACTILE_FLOW_TIME_KEY,
    TACTILE_HISTORY_KEY,
    TACTILE_NOISE_KEY,
    TACTILE_NOISY_KEY,
    TACTILE_VELOCITY_KEY,
)
from ttp_rl.spaces.tactile_flow import tactile_from_flow, tactile_to_flow

__all__ = ["FlowMatchingLoss", "sample_flow_time", "tactile_to_flow", "tactile_from_flow"]


def sample_flow_time(shape, *, distribution: Literal["beta", "uniform"] = "beta", device=None,
                     dtype=torch.float32, generator: torch.Generator | None = None) -> torch.Tensor:
    """Draw flow times ``tau`` (0 = noise, 1 = data).

    ``"uniform"``: ``U[0, 1)``. ``"beta"``: Being-H0.5's Beta(1.5, 1)-shaped schedule, which puts
    more weight near the noise end: ``s ~ Beta(1.5, 1)`` (drawn as ``u**(1/1.5)``), ``tau =
    0.999 (1 - s)``. Being-H0.5 writes ``(0.999 - s) / 0.999``, which can fall slightly below 0;
    this form (openpi's, mirrored to the paper's convention) stays in [0, 0.999].
    """
    u = torch.rand(shape, device=device, dtype=dtype, generator=generator)
    if distribution == "uniform":
        return u
    if distribution == "beta":
        return 0.999 * (1.0 - u.pow(1.0 / 1.5))
    raise ValueError(f"unknown flow-time distribution {distribution!r}; use 'beta' or 'uniform'")


class FlowMatchingLoss(LossModule):
    """Masked flow-matching loss over the action chunk and the tactile chunk (paper Eq. total_loss).

    The loss never looks inside the model: it writes ``noise``, ``flow_time`` and ``noisy`` for each
    modality into (a copy of) the tensordict, runs the velocity network, and reads the velocities
    it wrote. Noise and flow time already present in the input are used as they are (so the loss
    can be checked against a hand computation).

    Masks: the action error counts where ``action_mask [*B, 200]`` is True and the step is not
    padding (``action_is_pad [*B, K]``); the tactile error where the hand has a sensor
    (``tactile_available [*B, hands]``) and the step is not padding. Masked entries are selected
    out (``where``), so NaN or huge values there cannot leak into the loss.

    Args:
        velocity_network: a policy from :func:`ttp_rl.modules.make_ttp_policy` (its
            ``velocity_module`` is used) or any TensorDictModule that reads the noisy chunks and
            flow times and writes the velocities.

    Keyword Args:
        lambda_act, lambda_tac: loss weights (1.0 and 1.0 in the paper's Table "Hyperparameters").
        time_distribution: ``"beta"`` or ``"uniform"`` (see :func:`sample_flow_time`).
        predict_tactile: include the tactile term; ``None`` = whether the network writes the
            tactile velocity (``False`` for the "w/o tac-pred" ablation, where no ``loss_tactile``
            is returned).
        tactile_residual: run the tactile flow on the change from the last reading (see the
            module docstring); ``None`` = the network's ``tactile_residual`` attribute (which
            :func:`~ttp_rl.modules.make_ttp_policy` sets from ``TTPConfig.tactile_residual``),
            else ``False`` (the paper's absolute form).
        tactile_weighting: ``"velocity"`` (the paper's velocity MSE) or ``"clean"``: the tactile
            velocity error weighted by ``(1 - tau)^2``, which is the squared error of the clean
            chunk the velocity implies, ``x_tau + (1 - tau) v`` vs ``x1`` (an x1-prediction loss,
            the same for any velocity head). The velocity MSE weights that clean-chunk error by
            ``1 / (1 - tau)^2``, most where the input is nearly clean.
        reduction: ``"mean"`` (masked mean), ``"sum"`` or ``"none"``.

    Returns (forward): a TensorDict with ``loss_action`` (and ``loss_tactile``), weighted, plus
    the diagnostics ``mse_action`` / ``mse_tactile`` (unweighted) and ``flow_time_action`` /
    ``flow_time_tactile`` (batch means).

    Examples:
        >>> import torch
        >>> from ttp_rl.modules import make_ttp_policy, TTPConfig, make_fake_batch
        >>> from ttp_rl.objectives import FlowMatchingLoss
        >>> cfg = TTPConfig.tiny(width=64, expert_width=32, depth=2, heads=2, image_size=16,
        ...                      patch_size=8, chunk=4)
        >>> policy = make_ttp_policy(cfg)
        >>> loss = FlowMatchingLoss(policy)
        >>> out = loss(make_fake_batch(cfg, batch_size=2))
        >>> (out["loss_action"] + out["loss_tactile"]).backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys of the loss.

        Attributes:
            action: clean action chunk x1, ``[*B, K, 200]``.
            action_mask: bool ``[*B, 200]``, dims that count.
            action_is_pad: bool ``[*B, K]``, padded steps (both modalities).
            action_noise, action_flow_time, action_noisy, action_velocity: x0, tau ``[*B]``,
                x_tau and the predicted velocity.
            tactile: clean tactile chunk in [0, 1], ``[*B, K, hands, 351]``.
            tactile_available: bool ``[*B, hands]``.
            tactile_noise, tactile_flow_time, tactile_noisy, tactile_velocity: as for the action,
                in tactile flow space.
            tactile_history: the strided history ``[*B, L, hands, 351]``; its newest frame
                ``o_t`` is the reference of residual touch.
        """

        action: NestedKey = ACTION_CHUNK_KEY
        action_mask: NestedKey = ACTION_MASK_KEY
        action_is_pad: NestedKey = ACTION_IS_PAD_KEY
        action_noise: NestedKey = ACTION_NOISE_KEY
        action_flow_time: NestedKey = ACTION_FLOW_TIME_KEY
        action_noisy: NestedKey = ACTION_NOISY_KEY
        action_velocity: NestedKey = ACTION_VELOCITY_KEY
        tactile: NestedKey = TACTILE_CHUNK_KEY
        tactile_available: NestedKey = TACTILE_AVAILABLE_KEY
        tactile_noise: NestedKey = TACTILE_NOISE_KEY
        tactile_flow_time: NestedKey = TACTILE_FLOW_TIME_KEY
        tactile_noisy: NestedKey = TACTILE_NOISY_KEY
        tactile_velocity: NestedKey = TACTILE_VELOCITY_KEY
        tactile_history: NestedKey = TACTILE_HISTORY_KEY

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(self, velocity_network: TensorDictModuleBase, *, lambda_act: float = 1.0,
                 lambda_tac: float = 1.0, time_distribution: Literal["beta", "uniform"] = "beta",
                 predict_tactile: bool | None = None, tactile_residual: bool | None = None,
                 tactile_weighting: Literal["velocity", "clean"] = "velocity",
                 reduction: str = "mean") -> None:
        super().__init__()
        net = getattr(velocity_network, "velocity_module", velocity_network)
        self.velocity_network = net
        if predict_tactile is None:
            predict_tactile = TACTILE_VELOCITY_KEY in net.out_keys
        self.predict_tactile = predict_tactile
        if tactile_residual is None:  # make_ttp_policy's networks say; others: the paper's form
            tactile_residual = getattr(net, "tactile_residual", False)
        self.tactile_residual = bool(tactile_residual)
        self.lambda_act, self.lambda_tac = lambda_act, lambda_tac
        if time_distribution not in ("beta", "uniform"):
            raise ValueError(f"unknown time_distribution {time_distribution!r}")
        self.time_distribution = time_distribution
        if tactile_weighting not in ("velocity", "clean"):
            raise ValueError(f"FlowMatchingLoss: tactile_weighting must be 'velocity' or 'clean', "
                             f"got {tactile_weighting!r}")
        self.tactile_weighting = tactile_weighting
        self.reduction = reduction
        self._in_keys = None

    @property
    def out_keys(self):
        keys = ["loss_action", "mse_action", "flow_time_action"]
        if self.predict_tactile:
            keys += ["loss_tactile", "mse_tactile", "flow_time_tactile"]
        return keys

    def _set_in_keys(self):
        tk = self.tensor_keys
        keys = [tk.action, tk.action_mask, tk.action_is_pad]
        if self.predict_tactile:
            keys += [tk.tactile, tk.tactile_available]
            if self.tactile_residual:
                keys.append(tk.tactile_history)
        produced = {tk.action_noise, tk.action_flow_time, tk.action_noisy, tk.tactile_noise,
                    tk.tactile_flow_time, tk.tactile_noisy}
        keys += [k for k in self.velocity_network.in_keys if k not in produced]
        self._in_keys = list(dict.fromkeys(keys))

    @property
    def in_keys(self):
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    def set_keys(self, **kwargs) -> None:
        super().set_keys(**kwargs)
        self._in_keys = None

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _get(self, td: TensorDictBase, key: NestedKey, what: str) -> torch.Tensor:
        value = td.get(key, None)
        if value is None:
            raise KeyError(f"FlowMatchingLoss: missing {what} at key {key!r}")
        return value

    def _noise_and_time(self, td, x1, noise_key, time_key):
        """Use the input's noise/time when present, else draw them; ``x1 [*B, K, ...]``."""
        noise = td.get(noise_key, None)
        if noise is None:
            noise = torch.randn_like(x1)
        elif noise.shape != x1.shape:
            raise ValueError(f"key {noise_key!r}: expected shape {list(x1.shape)}, got {list(noise.shape)}")
        tau = td.get(time_key, None)
        if tau is None:
            tau = sample_flow_time(td.batch_size, distribution=self.time_distribution,
                                   device=x1.device, dtype=x1.dtype)
        elif tau.shape != td.batch_size:
            raise ValueError(f"key {time_key!r}: expected shape {list(td.batch_size)}, got {list(tau.shape)}")
        return noise, tau

    @staticmethod
    def _interpolate(x0, x1, tau):
        t = tau.reshape(tau.shape + (1,) * (x1.ndim - tau.ndim))  # [*B, 1, ...]
        return (1.0 - t) * x0 + t * x1, x1 - x0

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tk = self.tensor_keys
        td = tensordict.copy()
        nb = td.batch_dims
        x1_act = self._get(td, tk.action, "the action chunk [*B, K, 200]")
        is_pad = self._get(td, tk.action_is_pad, "the chunk pad mask bool [*B, K]")
        act_mask = self._get(td, tk.action_mask, "the action dim mask bool [*B, 200]")
        if is_pad.shape != x1_act.shape[: nb + 1]:
            raise ValueError(
                f"key {tk.action_is_pad!r}: expected shape {list(x1_act.shape[: nb + 1])} "
                f"(chunk length of {tk.action!r}), got {list(is_pad.shape)}"
            )
        x0, tau = self._noise_and_time(td, x1_act, tk.action_noise, tk.action_flow_time)
        x_tau, u_act = self._interpolate(x0, x1_act, tau)
        td.set(tk.action_noise, x0)
        td.set(tk.action_flow_time, tau)
        td.set(tk.action_noisy, x_tau)
        if self.predict_tactile:
            reference = None
            if self.tactile_residual:  # the newest history frame o_t, [*B, hands, 351]
                reference = self._get(td, tk.tactile_history,
                                      "the tactile history [*B, L, hands, 351]")[..., -1, :, :]
            x1_tac = tactile_to_flow(
                self._get(td, tk.tactile, "the tactile chunk [*B, K, hands, 351]"), reference)
            if x1_tac.shape[: nb + 1] != x1_act.shape[: nb + 1]:
                raise ValueError(
                    f"key {tk.tactile!r}: chunk shape {list(x1_tac.shape)} does not match "
                    f"{tk.action!r} {list(x1_act.shape)} (same [*B, K] expected)"
                )
            available = self._get(td, tk.tactile_available, "tactile availability bool [*B, hands]")
            y0, tau_tac = self._noise_and_time(td, x1_tac, tk.tactile_noise, tk.tactile_flow_time)
            y_tau, u_tac = self._interpolate(y0, x1_tac, tau_tac)
            td.set(tk.tactile_noise, y0)
            td.set(tk.tactile_flow_time, tau_tac)
            td.set(tk.tactile_noisy, y_tau)

        td = self.velocity_network(td)

        v_act = self._get(td, tk.action_velocity, "the predicted action velocity")
        mask = (~is_pad)[..., None] & act_mask[..., None, :]  # [*B, K, 200]
        err = torch.where(mask, v_act - u_act, 0.0).pow(2)  # [*B, K, 200]; no NaN grads from pads
        mse_act = self._reduce_loss(err, mask=mask)
        out = {
            "loss_action": self.lambda_act * mse_act,
            "mse_action": mse_act.detach(),
            "flow_time_action": tau.detach().mean(),
        }
        if self.predict_tactile:
            v_tac = self._get(td, tk.tactile_velocity, "the predicted tactile velocity")
            mask = (~is_pad)[..., None, None] & available[..., None, :, None]  # [*B, K, hands, 1]
            err = torch.where(mask, v_tac - u_tac, 0.0).pow(2)  # [*B, K, hands, 351]
            if self.tactile_weighting == "clean":  # |x_tau + (1 - tau) v - x1|^2
                t = tau_tac.reshape(tau_tac.shape + (1,) * (err.ndim - tau_tac.ndim))
                err = err * (1.0 - t).pow(2)
            mse_tac = self._reduce_loss(err, mask=mask)
            out.update(loss_tactile=self.lambda_tac * mse_tac, mse_tactile=mse_tac.detach(),
                       flow_time_tactile=tau_tac.detach().mean())
        return TensorDict(out, batch_size=[])
