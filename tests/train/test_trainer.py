"""The training loop: learns, resumes exactly after a kill, stops cleanly on NaN."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import LossModule

from ttp_rl.train.data_order import ResumableBatchOrder
from ttp_rl.train.trainer import TrainingDiverged, train, warmup_cosine


class _Regression(LossModule):
    """A real (if small) LossModule: noisy linear regression with a stochastic term."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, td):
        noise = 0.01 * torch.randn_like(td["y"])  # consumes the global RNG, like flow matching
        err = self.net(td["x"]) - (td["y"] + noise)
        return TensorDict({"loss_mse": err.square().mean(), "diag_abs": err.abs().mean().detach()})


def _data(n=64):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(n, 3, generator=g)
    return x, x @ torch.tensor([[1.0], [-2.0], [0.5]])


def _setup(seed=0):
    torch.manual_seed(seed)
    net = torch.nn.Linear(3, 1)
    loss = _Regression(net)
    opt = torch.optim.AdamW(net.parameters(), lr=5e-2, weight_decay=1e-5)
    sched = warmup_cosine(opt, total_steps=12, warmup_ratio=0.05)
    return net, loss, opt, sched


def _batches(fail_at=None):
    x, y = _data()

    def make(start):
        order = ResumableBatchOrder(num_samples=len(x), batch_size=8, seed=1, start_batch=start)
        for i, idx in enumerate(order, start=start):
            if fail_at is not None and i == fail_at:
                raise KeyboardInterrupt("killed")
            yield TensorDict({"x": x[idx], "y": y[idx]}, batch_size=[len(idx)])

    return make


def test_learns_and_logs(tmp_path):
    net, loss, opt, sched = _setup()
    evals = []
    res = train(model=net, loss_module=loss, optimizer=opt, scheduler=sched, batches=_batches(),
                total_steps=12, run_dir=tmp_path, eval_every=6, log_every=3, progress=False,
                evaluate=lambda s: evals.append(s) or {"w0": float(net.weight[0, 0].detach())})
    assert res.steps == 12 and [e["step"] for e in res.evals] == [0, 6, 12] and evals == [0, 6, 12]
    assert res.history[-1]["loss_mse"] < res.history[0]["loss_mse"]
    assert "diag_abs" in res.history[0] and "samples_per_s" in res.history[0]
    assert (tmp_path / "checkpoints" / "step_00000012" / "model.safetensors").exists()


def test_resume_after_kill_is_exact(tmp_path):
    net, loss, opt, sched = _setup()
    train(model=net, loss_module=loss, optimizer=opt, scheduler=sched, batches=_batches(),
          total_steps=12, run_dir=tmp_path / "full", checkpoint_every=4, progress=False)
    want = [p.detach().clone() for p in net.parameters()]

    net, loss, opt, sched = _setup()
    with pytest.raises(KeyboardInterrupt):
        train(model=net, loss_module=loss, optimizer=opt, scheduler=sched,
              batches=_batches(fail_at=6), total_steps=12, run_dir=tmp_path / "cut",
              checkpoint_every=4, progress=False)
    torch.manual_seed(1234)  # a new process: the RNG comes from the checkpoint, not from here
    net, loss, opt, sched = _setup(seed=99)
    res = train(model=net, loss_module=loss, optimizer=opt, scheduler=sched, batches=_batches(),
                total_steps=12, run_dir=tmp_path / "cut", checkpoint_every=4, progress=False,
                resume=True)
    assert res.resumed_from == 4
    for a, b in zip(want, net.parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("every_step", [False, True])
def test_nan_loss_stops_and_keeps_last_good_checkpoint(tmp_path, every_step):
    """By default the first non-finite loss is recorded on the device and read where the host
    syncs anyway (here the step-8 checkpoint); every_step reads it at once and names its terms."""
    net, loss, opt, sched = _setup()
    x, y = _data()

    def batches(start):
        for i, idx in enumerate(ResumableBatchOrder(num_samples=64, batch_size=8, seed=1), start):
            yy = y[idx] * (float("nan") if i == 5 else 1.0)
            yield TensorDict({"x": x[idx], "y": yy}, batch_size=[8])

    with pytest.raises(TrainingDiverged, match=r"non-finite loss at step 6.*step_00000004") as e:
        train(model=net, loss_module=loss, optimizer=opt, scheduler=sched, batches=batches,
              total_steps=12, run_dir=tmp_path, checkpoint_every=4, progress=False,
              check_finite_every_step=every_step)
    assert sorted(p.name for p in (tmp_path / "checkpoints").glob("step_*")) == ["step_00000004"]
    assert ("=nan" in str(e.value)) == every_step  # the failing step's terms, when read at once


class _MeanSquare(LossModule):
    """A deterministic mean-squared-error LossModule (no noise: equal batches, equal losses)."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, td):
        return TensorDict({"loss_mse": (self.net(td["x"]) - td["y"]).square().mean()})


def test_accumulated_micro_batches_step_as_their_union():
    x, y = _data()
    big = [TensorDict({"x": x[i:i + 8], "y": y[i:i + 8]}, batch_size=[8]) for i in range(0, 48, 8)]
    halves = [h for b in big for h in (b[:4], b[4:])]
    params = []
    for accumulate, batches in ((1, big), (2, halves)):
        torch.manual_seed(0)
        net = torch.nn.Linear(3, 1)
        opt = torch.optim.SGD(net.parameters(), lr=0.1)
        res = train(model=net, loss_module=_MeanSquare(net), optimizer=opt, scheduler=None,
                    batches=lambda start, b=batches: iter(b[start:]), total_steps=6,
                    accumulate=accumulate, log_every=3, progress=False)
        assert res.steps == 6
        params.append([p.detach().clone() for p in net.parameters()])
    for a, b in zip(*params, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="accumulate must be an int >= 1"):
        train(model=net, loss_module=_MeanSquare(net), optimizer=opt, scheduler=None,
              batches=lambda start: iter(big), total_steps=1, accumulate=0, progress=False)


def test_resume_with_accumulation_starts_at_the_right_micro_batch(tmp_path):
    net, loss, opt, sched = _setup()
    train(model=net, loss_module=loss, optimizer=opt, scheduler=sched, batches=_batches(),
          total_steps=12, run_dir=tmp_path / "full", checkpoint_every=4, accumulate=2,
          progress=False)
    want = [p.detach().clone() for p in net.parameters()]
    net, loss, opt, sched = _setup()
    with pytest.raises(KeyboardInterrupt):  # micro-batch 13: step 7's second
        train(model=net, loss_module=loss, optimizer=opt, scheduler=sched,
              batches=_batches(fail_at=13), total_steps=12, run_dir=tmp_path / "cut",
              checkpoint_every=4, accumulate=2, progress=False)
    net, loss, opt, sched = _setup(seed=99)
    res = train(model=net, loss_module=loss, optimizer=opt, scheduler=sched, batches=_batches(),
                total_steps=12, run_dir=tmp_path / "cut", checkpoint_every=4, accumulate=2,
                progress=False, resume=True)
    assert res.resumed_from == 4
    for a, b in zip(want, net.parameters(), strict=True):
        assert torch.equal(a, b)
