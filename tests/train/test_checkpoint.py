"""Checkpoints: exact round trip, atomic replacement, no pickle, clear errors."""

import json
import random

import numpy as np
import pytest
import torch

from ttp_rl.train import checkpoint as ck


def _trained_adamw(steps=3):
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2, betas=(0.9, 0.95), weight_decay=1e-5)
    for _ in range(steps):
        opt.zero_grad()
        model(torch.randn(5, 4)).square().mean().backward()
        opt.step()
    return model, opt


def test_round_trip_resumes_identically(tmp_path):
    model, opt = _trained_adamw()
    path = ck.save_checkpoint(tmp_path, step=3, model_state=model.state_dict(),
                              optimizer_state=opt.state_dict(),
                              extra_tensors={"normalizer.q01": torch.arange(3.0)},
                              state={"config": {"lr": 1e-2}, "epoch": 1})
    assert path.name == "step_00000003"
    # continue the original for one step
    x = torch.randn(5, 4)
    rng = torch.get_rng_state()
    opt.zero_grad()
    model(x).square().mean().backward()
    opt.step()
    want = [p.detach().clone() for p in model.parameters()]
    # restore into fresh objects and take the same step
    model2, opt2 = _trained_adamw(steps=0)
    got = ck.load_checkpoint(tmp_path)
    model2.load_state_dict(got.model)
    opt2.load_state_dict(got.optimizer)
    torch.set_rng_state(rng)
    opt2.zero_grad()
    model2(x).square().mean().backward()
    opt2.step()
    for a, b in zip(want, model2.parameters(), strict=True):
        assert torch.equal(a, b)
    assert got.step == 3 and got.state["epoch"] == 1
    assert torch.equal(got.extra["normalizer.q01"], torch.arange(3.0))
    assert opt2.param_groups[0]["betas"] == (0.9, 0.95)


def test_rng_states_restored(tmp_path):
    torch.manual_seed(1)
    random.seed(2)
    np.random.seed(3)  # noqa: NPY002 - the legacy global state is what we checkpoint
    ck.save_checkpoint(tmp_path, step=1, model_state={})
    want = (torch.rand(3), random.random(), np.random.rand())  # noqa: NPY002
    torch.manual_seed(9)
    random.seed(9)
    np.random.seed(9)  # noqa: NPY002
    ck.load_checkpoint(tmp_path, restore_rng=True)
    got = (torch.rand(3), random.random(), np.random.rand())  # noqa: NPY002
    assert torch.equal(want[0], got[0]) and want[1] == got[1] and want[2] == got[2]


def test_latest_and_pruning(tmp_path):
    for step in (1, 2, 3):
        ck.save_checkpoint(tmp_path, step=step, model_state={"w": torch.full((2,), float(step))},
                           keep_last=2)
    assert sorted(p.name for p in tmp_path.glob("step_*")) == ["step_00000002", "step_00000003"]
    assert ck.load_checkpoint(tmp_path).model["w"][0] == 3.0
    assert not list(tmp_path.glob(".*tmp"))


def test_interrupted_write_keeps_previous(tmp_path, monkeypatch):
    ck.save_checkpoint(tmp_path, step=1, model_state={"w": torch.ones(2)})

    def boom(*a, **k):
        raise KeyboardInterrupt  # a kill in the middle of writing the new checkpoint

    monkeypatch.setattr(ck, "save_file", boom)
    with pytest.raises(KeyboardInterrupt):
        ck.save_checkpoint(tmp_path, step=2, model_state={"w": torch.zeros(2)})
    got = ck.load_checkpoint(tmp_path)
    assert got.step == 1 and torch.equal(got.model["w"], torch.ones(2))
    assert not list(tmp_path.glob(".step_*"))


def test_bad_checkpoints(tmp_path):
    with pytest.raises(ck.CheckpointError, match="no state.json"):
        ck.load_checkpoint(tmp_path)
    path = ck.save_checkpoint(tmp_path, step=1, model_state={"w": torch.ones(2)})
    (path / "model.safetensors").write_bytes(b"\x00garbage")
    with pytest.raises(ck.CheckpointError, match="cannot read tensors"):
        ck.load_checkpoint(path)
    meta = json.loads((path / "state.json").read_text())
    meta["format"] = "pickle"
    (path / "state.json").write_text(json.dumps(meta))
    with pytest.raises(ck.CheckpointError, match="unknown format"):
        ck.load_checkpoint(path)
