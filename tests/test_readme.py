"""The README's model code block runs as documented."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_components_block_runs(capsys):
    block = next(b for b in _blocks() if 'components={"tactile_history_encoder"' in b)
    scope: dict = {}
    exec(compile(block, f"{README}:components block", "exec"), scope)
    policy, context = scope["policy"], scope["context"]
    printed = capsys.readouterr().out
    assert "tactile_history_encoder" in printed and "MeanTouch" in printed
    assert policy.experts.gate is None
    assert scope["mine"].module.proj.weight.grad is not None  # the user's encoder got a gradient
    config = scope["config"]
    k = context.get(scope["keys"].CONTEXT_KEYS_KEY)
    assert k.shape[:2] == (2, config.depth)


@pytest.mark.sim
@pytest.mark.slow
def test_the_pipeline_block_runs():
    """The README's env + collector block, as written (it collects 2 x 24 frames)."""
    block = next(b for b in _blocks() if "Collector(env, actor" in b)
    exec(compile(block, f"{README}:pipeline block", "exec"), {})


def test_the_embodiment_file_in_the_readme_loads_and_projects():
    import torch
    import yaml

    from ttp_rl.spaces.embodiment_file import embodiment_from_dict
    from ttp_rl.spaces.tactile_robot import embodiment_projector

    (block,) = [b for b in re.findall(r"```yaml\n(.*?)```", README.read_text(), flags=re.S)
                if "ttp_rl-embodiment-v1" in b]
    emb = embodiment_from_dict(yaml.safe_load(block), source="README")
    assert emb.native_dim == 12 and emb.tactile_sensor == "cell_grid"
    proj = embodiment_projector(emb)
    assert proj(torch.zeros(2, proj.num_cells)).shape == (2, 351)
