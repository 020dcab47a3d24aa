import logging

import pytest
import torch

from ttp_rl.modules import TTPConfig, build_components, get_config

log = logging.getLogger(__name__)


def test_presets_validate_and_keep_paper_proportions():
    for name in ("tiny", "small", "paper"):
        cfg = get_config(name)
        assert cfg.num_image_tokens > cfg.num_answer_tokens, name
    tiny = TTPConfig.tiny()
    assert (tiny.image_size, tiny.num_views, tiny.chunk, tiny.history) == (64, 1, 32, 4)
    assert tiny.mpg and tiny.tactile_expert and tiny.num_denoise_steps == 10
    assert (tiny.mpg_lambda, tiny.mpg_tau, tiny.mpg_projections) == (0.1, 1.0, 32)


@pytest.mark.parametrize("changes, match", [
    (dict(width=0), "width"),
    (dict(image_size=30, patch_size=4), "patch_size"),
    (dict(time_distribution="gauss"), "time_distribution"),
    (dict(understanding="internvl"), "vlm_path"),
    (dict(heads=6, kv_heads=4), "kv_heads"),
])
def test_bad_values_name_the_field(changes, match):
    with pytest.raises(ValueError, match=match):
        TTPConfig.tiny(**changes)


def test_unknown_preset():
    with pytest.raises(KeyError, match="huge"):
        get_config("huge")


def test_paper_config_parameter_count_on_meta_device():
    cfg = TTPConfig.paper()
    with torch.device("meta"):
        parts = build_components(cfg)
    model = torch.nn.ModuleList(m for n, m in parts.items() if m is not None and n in (
        "image_encoder", "text_encoder", "state_encoder", "tactile_history_encoder",
        "understanding", "experts"))

    def count(*names):
        return sum(p.numel() for n in names for p in parts[n].parameters())

    total = sum(p.numel() for p in model.parameters())
    experts = sum(p.numel() for e in ("action_expert", "tactile_expert")
                  for p in parts[e].layers.parameters())
    understanding = count("image_encoder", "text_encoder", "understanding")
    log.info("paper config: %.3fB parameters (understanding %.3fB, experts' layers %.3fB)",
             total / 1e9, understanding / 1e9, experts / 1e9)
    # Qwen3-0.6B's 28 decoder layers hold ~0.44B parameters; two such experts
    assert 0.85e9 < experts < 0.90e9
    # Qwen3-1.7B-shaped language model (+ its 151,936-token embedding)
    assert 1.70e9 < understanding < 1.75e9
    assert 2.5e9 < total < 2.7e9
    assert all(p.device.type == "meta" for p in model.parameters())
