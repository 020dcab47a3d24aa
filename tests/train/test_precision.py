"""Precision by hardware: bf16 autocast only where bf16 is native (ttp_rl/train/precision.py)."""

import logging

import pytest
import torch

from ttp_rl.train import precision as P
from ttp_rl.train.precision import cpu_info, native_bf16, resolve_precision


def _no_env(monkeypatch):
    monkeypatch.delenv(P.ENV_OVERRIDE, raising=False)


@pytest.mark.parametrize(("amx", "avx512_bf16", "native"),
                         [(False, False, False), (True, False, True), (False, True, True)])
def test_auto_follows_the_cpus_bf16_features(monkeypatch, amx, avx512_bf16, native):
    _no_env(monkeypatch)
    info = {"cpu": "Test CPU", "capability": "AVX2", "amx_bf16": amx, "avx512_bf16": avx512_bf16,
            "threads": 2}
    monkeypatch.setattr(P, "cpu_info", lambda: dict(info))
    monkeypatch.setattr(P, "_onednn_bf16", lambda: True)
    assert native_bf16("cpu")[0] is native
    p = resolve_precision("auto", device="cpu")
    assert p.dtype == (torch.bfloat16 if native else None)
    assert p.name == ("bf16" if native else "fp32") and p.native_bf16 is native
    assert "Test CPU" in p.reason
    d = p.as_dict()
    assert d["precision"] == p.name and d["requested"] == "auto" and d["cpu"] == "Test CPU"


def test_env_override_forces_the_answer(monkeypatch):
    monkeypatch.setenv(P.ENV_OVERRIDE, "0")
    assert resolve_precision("auto").dtype is None
    monkeypatch.setenv(P.ENV_OVERRIDE, "1")
    assert resolve_precision("auto").dtype == torch.bfloat16
    monkeypatch.setenv(P.ENV_OVERRIDE, "yes")
    with pytest.raises(ValueError, match="TTP_RL_NATIVE_BF16='yes'"):
        native_bf16("cpu")


def test_forced_bf16_without_native_warns_with_the_measured_slowdown(monkeypatch, caplog):
    monkeypatch.setenv(P.ENV_OVERRIDE, "0")
    with caplog.at_level(logging.WARNING, logger=P.__name__):
        p = resolve_precision(True)
    assert p.dtype == torch.bfloat16 and p.requested == "true" and not p.native_bf16
    assert "measured" in p.reason
    assert any("no native bf16" in r.getMessage() and "x the time of fp32" in r.getMessage()
               for r in caplog.records)


def test_false_is_fp32_and_bad_requests_are_named(monkeypatch):
    monkeypatch.setenv(P.ENV_OVERRIDE, "1")
    p = resolve_precision("false")
    assert p.dtype is None and p.requested == "false"
    with p.autocast():
        assert torch.ones(2, 2) @ torch.ones(2, 2) is not None
        assert not torch.is_autocast_enabled("cpu")
    with pytest.raises(ValueError, match="bf16='fast'"):
        resolve_precision("fast")


def test_bf16_autocast_context(monkeypatch):
    monkeypatch.setenv(P.ENV_OVERRIDE, "1")
    with resolve_precision("auto").autocast():
        assert (torch.ones(4, 4) @ torch.ones(4, 4)).dtype == torch.bfloat16


def test_cpu_info_names_the_machine():
    info = cpu_info()
    assert info["cpu"] and info["capability"] == torch.backends.cpu.get_cpu_capability()
    assert isinstance(info["amx_bf16"], bool) and isinstance(info["avx512_bf16"], bool)
    assert info["threads"] == torch.get_num_threads()


def test_a_capped_onednn_is_not_native(monkeypatch):
    """The CPU has AVX512-BF16 but oneDNN may not use it (ONEDNN_MAX_CPU_ISA=AVX2): emulated."""
    _no_env(monkeypatch)
    monkeypatch.setattr(P, "cpu_info", lambda: {"cpu": "Test CPU", "capability": "AVX512",
                                                "amx_bf16": False, "avx512_bf16": True,
                                                "threads": 2})
    monkeypatch.setattr(P, "_onednn_bf16", lambda: False)
    native, why = native_bf16("cpu")
    assert not native and "oneDNN" in why
    assert resolve_precision("auto").dtype is None
