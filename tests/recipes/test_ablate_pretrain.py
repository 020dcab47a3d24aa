"""recipes/ablate_pretrain.py: the ablation cells (variants at all the data, the full model's
data scaling), each scored on the held-out test split, and the report's tables and figure."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

import ablate_pretrain  # noqa: E402


def _compose(*overrides):
    from hydra import initialize_config_dir

    with initialize_config_dir(str(ablate_pretrain.CONFIG_DIR), version_base=None):
        from hydra import compose

        return compose("ablate_pretrain", overrides=list(overrides))


def test_the_cells_are_the_variants_then_the_data_scaling():
    cells = ablate_pretrain.cells_of(_compose("seeds=[0,1]"))
    names = [c.name for c in cells]
    assert names[:2] == ["full/data1-seed0", "full/data1-seed1"]
    assert "neither/data1-seed1" in names and "full/data0.1-seed0" in names
    assert len(cells) == (4 + 3) * 2  # full at 1.0 is shared by both tables
    ov = ablate_pretrain.cell_overrides(_compose(), "no_mpg", 0.25)
    assert "model.mpg=false" in ov and "model.tactile_expert=true" in ov
    assert "data.fraction=0.25" in ov and "train.time_budget_s=null" in ov
    from hydra import compose, initialize_config_dir

    from ttp_rl.data.corpus import DEFAULT_MIX, corpus_name

    with initialize_config_dir(str(ablate_pretrain.CONFIG_DIR), version_base=None):
        default, mine = compose("pretrain_bc"), compose("pretrain_bc", ["data.path=/my/data"])
        human = compose("pretrain_bc", ["data.mix.sim=0"])
    assert ablate_pretrain.data_identity(default) == f"corpus:{corpus_name(DEFAULT_MIX)}"
    assert ablate_pretrain.data_identity(mine) == "/my/data"
    assert ablate_pretrain.data_identity(human) != ablate_pretrain.data_identity(default)
    with pytest.raises(SystemExit, match=r"unknown variants \['no_vision'\]"):
        ablate_pretrain.cells_of(_compose("variants=[full,no_vision]"))


@pytest.mark.slow
def test_a_quick_ablation_scores_every_cell_on_the_test_split(tmp_path):
    from hydra import compose, initialize_config_dir

    from ttp_rl.data.synthetic import generate_dataset

    data = tmp_path / "syn"
    generate_dataset(data, episodes=5, seed=3, workers=1)
    small = ["model.width=96", "model.expert_width=96", "model.depth=1", "data.chunk=8",
             "data.history=2", "data.stride=2", f"data.path={data}"]
    overrides = ["ablate.quick=true", "variants=[full,neither]", "fractions=[0.5,1.0]",
                 "seeds=[0]", "test_fraction=0.2", f"out_dir={tmp_path / 'abl'}", "threads=1",
                 "pretrain=[" + ",".join(f"'{o}'" for o in small) + "]"]
    with initialize_config_dir(str(ablate_pretrain.CONFIG_DIR), version_base=None):
        report = ablate_pretrain.run(compose("ablate_pretrain", overrides=overrides))
        more = ablate_pretrain.run(compose("ablate_pretrain", overrides=[
            *overrides, "seeds=[0,1]", "ablate.report_only=true"]))  # seed 1 never ran
    assert not (tmp_path / "abl" / "full" / "data1-seed1").exists()  # nothing computed
    assert more["settings"]["cells"]["finished"] == 3 and more["settings"]["cells"]["total"] == 6
    assert more["rows"] == report["rows"] and report["settings"]["cells"]["missing"] == []
    assert "**Incomplete: 3 of 6 cells finished**" in (tmp_path / "abl" / "ablation.md").read_text()
    with initialize_config_dir(str(ablate_pretrain.CONFIG_DIR), version_base=None):
        ablate_pretrain.run(compose("ablate_pretrain", overrides=overrides))  # all cached
    rows = {(r["variant"], r["fraction"]): r for r in report["rows"]}
    assert set(rows) == {("full", 1.0), ("neither", 1.0), ("full", 0.5)}
    for (variant, _), r in rows.items():
        assert r["steps"] == [2] and r["seeds"] == [0]
        motion = {"mpjpe", "pa_mpjpe", "mpjae", "pa_mpjae"}
        # without the tactile expert there is no touch prediction to score
        assert set(r["metrics"]) == (motion if variant == "neither" else motion | {"tactile_error"})
        assert r["metrics"]["mpjpe"]["n"] == 1 and r["metrics"]["mpjpe"]["mean"] > 0
    cell = json.loads((tmp_path / "abl" / "full" / "data0.5-seed0" / "cell.json").read_text())
    assert cell["result"]["train_samples"] < json.loads(
        (tmp_path / "abl" / "full" / "data1-seed0" / "cell.json").read_text()
    )["result"]["train_samples"]  # half the training episodes
    md = (tmp_path / "abl" / "ablation.md").read_text()
    assert "| w/o both |" in md and "| 50% |" in md and "| 23.57 |" in md  # the paper's, quoted
    assert "| 2 |" in md and (tmp_path / "abl" / "ablation.png").stat().st_size > 5000
