"""recipes/posttrain_plugin.py (the generic recipes/posttrain.py with task=PlugIn): checkpoint
loading (ttp_rl.train.pretrained), the tactile-blind actor (ttp_rl.envs.actor), tiny end-to-end
runs, and the custom-pipeline example."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from ttp_rl import keys

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

import _posttrain_init  # noqa: E402
import posttrain  # noqa: E402
import posttrain_plugin  # noqa: E402

from ttp_rl.train.pretrained import load_pretrained  # noqa: E402

METRIC_FIELDS = ("id_success", "ood_success", "expert_id_success", "expert_ood_success",
                 "episodes_per_split", "wall_s")


def _pretrain_checkpoint(root: Path, *, chunk: int = 32, **model_changes) -> Path:
    """A checkpoint in pretrain_bc.py's format: a tiny TTPPolicy and its composed config."""
    import pretrain_bc

    from ttp_rl.modules import make_ttp_policy
    from ttp_rl.train.checkpoint import save_checkpoint

    cfg = OmegaConf.load(pretrain_bc.CONFIG_DIR / "pretrain_bc.yaml")
    cfg.pop("hydra")
    cfg.run_dir = str(root)
    cfg.data.chunk = chunk
    for k, v in model_changes.items():
        cfg.model[k] = v
    policy = make_ttp_policy(pretrain_bc._model_config(cfg))
    save_checkpoint(root / "checkpoints", step=7, model_state=policy.state_dict(),
                    state={"extra_state": {"config": OmegaConf.to_container(cfg, resolve=True)}},
                    include_rng=False)
    return root


def _post_config(tactile: bool = True, **changes):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(posttrain_plugin.CONFIG_DIR), version_base=None):
        cfg = compose("posttrain_plugin")
    cfg.tactile = tactile
    for k, v in changes.items():
        OmegaConf.update(cfg, k, v, merge=False)
    return posttrain.model_config(cfg)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return _pretrain_checkpoint(tmp_path_factory.mktemp("pretrain"))


def test_load_pretrained_adapts_chunk_positions(checkpoint):
    from ttp_rl.modules import make_ttp_policy
    from ttp_rl.train.checkpoint import load_checkpoint

    config = _post_config()
    assert config.chunk == 24
    policy = make_ttp_policy(config)
    report = load_pretrained(policy, checkpoint / "checkpoints", config=config)
    assert report["step"] == 7 and not report["dropped"] and not report["missing"]
    assert len(report["adapted"]) == 2  # the action and tactile chunk positions, 32 -> 24
    saved = load_checkpoint(checkpoint / "checkpoints").model
    own = policy.state_dict()
    for name, value in saved.items():
        if name.endswith(("action.encoder.pos", "tactile.encoder.pos")):
            assert value.shape[1] == 32 and own[name].shape[1] == 24
            torch.testing.assert_close(own[name], value[:, :24])
        else:
            torch.testing.assert_close(own[name], value)


def test_load_pretrained_blind_drops_tactile_expert(checkpoint):
    from ttp_rl.modules import make_ttp_policy
    from ttp_rl.train.checkpoint import load_checkpoint

    config = _post_config(tactile=False)
    policy = make_ttp_policy(config)
    report = load_pretrained(policy, checkpoint, config=config)
    dropped = report["dropped"]
    # the tactile expert's own weights, and the gate (the blind variant has no MPG)
    assert any(n.startswith("experts.tactile.") for n in dropped)
    assert all(n.startswith(("experts.tactile.", "experts.gate.")) for n in dropped), dropped
    assert not report["missing"]
    own = policy.state_dict()
    saved = load_checkpoint(checkpoint / "checkpoints").model
    torch.testing.assert_close(own["experts.action.layers.0.qkv"],
                               saved["experts.action.layers.0.qkv"])  # the action expert kept


def test_load_pretrained_architecture_mismatch_names_fields(checkpoint):
    from ttp_rl.modules import make_ttp_policy

    config = _post_config(**{"model.max_text_len": 48})
    with pytest.raises(ValueError, match="max_text_len: checkpoint 64 vs now 48"):
        load_pretrained(make_ttp_policy(config), checkpoint, config=config)


def test_resolve_init(tmp_path, checkpoint):
    cfg = OmegaConf.create({"init": "none"})
    assert _posttrain_init.resolve_init(cfg) == (None, {"mode": "none", "checkpoint": None})
    cfg = OmegaConf.create({"init": str(checkpoint)})
    path, rec = _posttrain_init.resolve_init(cfg)
    assert path == checkpoint / "checkpoints" and rec["mode"] == "path"
    cfg = OmegaConf.create({"init": "auto", "pretrain": {"search_dir": str(checkpoint.parent)}})
    path, rec = _posttrain_init.resolve_init(cfg)
    assert rec["mode"] == "auto:found"
    assert path.resolve() == (checkpoint / "checkpoints").resolve()
    with pytest.raises(SystemExit, match="not a pretrain_bc run directory"):
        _posttrain_init.resolve_init(OmegaConf.create({"init": str(tmp_path)}))


def test_env_actor_blind_ignores_touch():
    from ttp_rl.envs.actor import EnvActor
    from ttp_rl.modules import get_config, make_ttp_policy
    from ttp_rl.modules.fake import make_fake_batch
    from ttp_rl.spaces import EMBODIMENTS, Normalizer

    config = get_config("tiny", width=64, expert_width=32, depth=1, heads=2, chunk=4, history=2,
                        image_size=16, patch_size=8, max_text_len=16)
    policy = make_ttp_policy(config, tokenize=False)
    fit_x = torch.randn(64, keys.ACTION_DIM, generator=torch.Generator().manual_seed(1))
    ident = Normalizer.fit(fit_x, embodiment_ids=torch.full((64,), 3),
                           num_embodiments=len(EMBODIMENTS), mode="mean_std")
    obs = make_fake_batch(config, 2, targets=False, generator=torch.Generator().manual_seed(0))
    obs.set(keys.EMBODIMENT_KEY, torch.full((2,), 3))
    touched = obs.clone()
    touched.set(keys.TACTILE_HISTORY_KEY, torch.rand_like(obs.get(keys.TACTILE_HISTORY_KEY)))
    touched.set(keys.TACTILE_AVAILABLE_KEY, torch.ones(2, 2, dtype=torch.bool))

    def chunks(tactile: bool):
        actor = EnvActor(
            policy, state_normalizer=ident, action_normalizer=ident, tactile=tactile,
            autocast_dtype=None)
        # the privileged info the expert reads is not among the policy's inputs
        assert not any(isinstance(k, tuple) and k[0] == keys.ENV_INFO_KEY for k in actor.in_keys)
        outs = []
        for td in (obs, touched):
            torch.manual_seed(0)
            outs.append(actor(td.clone()).get(keys.ACTION_CHUNK_KEY))
        return outs

    blind = chunks(False)
    assert blind[0].shape == (2, 4, keys.ACTION_DIM)
    torch.testing.assert_close(blind[0], blind[1])  # touch never reaches the blind policy
    seeing = chunks(True)
    assert not torch.allclose(seeing[0], seeing[1])


def _run(tmp_path, cache, *overrides):
    from hydra import compose, initialize_config_dir

    base = [f"run_dir={tmp_path / 'run'}", f"demos.cache_dir={cache}", "demos.episodes=2",
            "train.steps=2", "train.batch_size=4", "eval.episodes_per_split=1",
            "task.max_episode_steps=40", "pretrain.search_dir=" + str(tmp_path / "none")]
    with initialize_config_dir(str(posttrain_plugin.CONFIG_DIR), version_base=None):
        cfg = compose("posttrain_plugin", overrides=[*base, *overrides])
    metrics = posttrain_plugin.run(cfg)
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(metrics))
    return on_disk


@pytest.fixture(scope="module")
def demo_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("demos")


@pytest.mark.sim
@pytest.mark.slow
def test_end_to_end_init_none(tmp_path, demo_cache):
    m = _run(tmp_path, demo_cache, "init=none", "log.rerun=true")
    rrds = sorted((tmp_path / "run" / "rerun").glob("eval_*.rrd"))
    assert {p.name.split("_")[1] for p in rrds} == {"id", "ood"}
    rerun = Path(sys.executable).with_name("rerun")
    verify = subprocess.run([str(rerun), "rrd", "verify", *map(str, rrds)], capture_output=True,
                            text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr
    for field in METRIC_FIELDS:
        assert field in m, field
    assert m["episodes_per_split"] == 1 and m["init"]["mode"] == "none"
    for field in ("id_success", "ood_success", "expert_id_success", "expert_ood_success"):
        assert 0.0 <= m[field] <= 1.0
    assert m["train"]["steps"] == 2 and m["tactile"] is True
    assert (tmp_path / "run" / "checkpoints" / "latest").exists()


@pytest.mark.sim
@pytest.mark.slow
def test_end_to_end_checkpoint_blind(tmp_path, demo_cache, checkpoint):
    m = _run(tmp_path, demo_cache, f"init={checkpoint}", "tactile=false", "eval.expert=false")
    assert m["init"]["mode"] == "path" and m["init"]["load"]["step"] == 7
    assert m["init"]["load"]["dropped"]  # the tactile expert of the checkpoint
    assert m["tactile"] is False and m["expert_id_success"] is None
    assert Path(m["demos"]["path"]).is_dir()
    from ttp_rl.train.checkpoint import load_checkpoint

    names = load_checkpoint(tmp_path / "run" / "checkpoints").model
    assert not any(n.startswith("experts.tactile.") for n in names)


@pytest.mark.sim
@pytest.mark.slow
def test_custom_pipeline_example():
    sys.path.insert(0, str(ROOT / "examples"))
    import custom_pipeline

    from ttp_rl.modules import get_config

    # the default text length (no override): every task's instruction fits it
    config = get_config("tiny", width=64, expert_width=32, depth=1, heads=2, chunk=8, history=2,
                        image_size=32, patch_size=8)
    batches = custom_pipeline.main(frames_per_batch=8, total_frames=16, config=config,
                                   max_episode_steps=30)
    assert len(batches) == 2
    b = batches[0]
    assert b.get(keys.ACTION_KEY).shape == (8, keys.ACTION_DIM)
    assert b.get(keys.ACTION_CHUNK_KEY).shape == (8, 8, keys.ACTION_DIM)
    assert b.get(keys.IMAGE_KEY).shape == (8, 1, 3, 32, 32)
    assert b.get(keys.TACTILE_HISTORY_KEY).shape == (8, 2, keys.NUM_HANDS, keys.NUM_TAXELS)


@pytest.mark.sim
@pytest.mark.slow
def test_custom_pipeline_example_runs_as_documented():
    """``python examples/custom_pipeline.py``, no arguments, as the README tells a user to."""
    import subprocess

    out = subprocess.run([sys.executable, str(ROOT / "examples" / "custom_pipeline.py")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "batch 2: 24 frames" in out.stderr + out.stdout


@pytest.mark.sim
def test_every_tasks_instruction_fits_every_preset():
    """Each registered task's instruction, with its begin / end tokens, fits the text length of
    every model preset (the tokenizer refuses longer ones)."""
    from ttp_rl.envs.tasks import TASKS, get_task
    from ttp_rl.modules import CONFIGS
    from ttp_rl.modules.tokenizer import tokenize_instructions

    for name in TASKS:
        text = get_task(name).instruction
        for preset, make in CONFIGS.items():
            tokens, mask = tokenize_instructions([text], make().max_text_len)
            assert int(mask.sum()) == len(text.encode()) + 2, (name, preset)
