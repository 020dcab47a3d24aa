"""recipes/pretrain_bc.py end to end: metrics and checkpoints, exact resume after a kill, torchrun,
ablation switches, bad input. Tiny sizes, a few steps, a small generated dataset."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from safetensors.torch import load_file

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "pretrain_bc.py"
SMALL = ["model.width=96", "model.expert_width=96", "model.depth=2", "train.batch_size=4",
         "eval.batches=1", "eval.batch_size=4", "train.log_every=1", "data.chunk=8",
         "data.history=2", "data.stride=2", "train.compile=false"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from ttp_rl.data.synthetic import generate_dataset

    out = tmp_path_factory.mktemp("data") / "syn"
    generate_dataset(out, episodes=5, seed=3, workers=1)
    return out


def _env(**extra):
    env = dict(os.environ, OMP_NUM_THREADS="1", OMP_WAIT_POLICY="PASSIVE", MUJOCO_GL="egl",
               **extra)
    env["PYTHONPATH"] = str(ROOT)
    return env


def _run(args, *, check=True, timeout=600, env=None):
    proc = subprocess.run([sys.executable, str(RECIPE), *args], cwd=ROOT, env=_env(**(env or {})),
                          capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"recipe failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}")
    return proc


def _weights(run_dir: Path, step: int) -> dict[str, torch.Tensor]:
    return load_file(str(run_dir / "checkpoints" / f"step_{step:08d}" / "model.safetensors"))


def test_short_run_writes_metrics_and_checkpoint(dataset, tmp_path):
    run_dir = tmp_path / "run"
    _run([f"data.path={dataset}", f"run_dir={run_dir}", "train.steps=3", "train.eval_every=0",
          "train.checkpoint_every=0", "log.rerun=true", "data.test_fraction=0.2", *SMALL])
    metrics = json.loads((run_dir / "metrics.json").read_text())
    # data.test_fraction: one of the 5 episodes held out and scored once, after training
    assert metrics["test_samples"] > 0 and set(metrics["test"]) == set(metrics["final"])
    rrd = run_dir / "rerun" / "val.rrd"  # validation predictions, one logged per evaluation
    verify = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(rrd)],
                            capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr
    for split in ("initial", "final"):
        for k in ("mpjpe", "pa_mpjpe", "mpjae", "pa_mpjae", "mpjpe_hold", "tactile_error",
                  "tactile_error_last_reading", "tactile_error_one_sample"):
            assert isinstance(metrics[split][k], float) and metrics[split][k] >= 0.0, (split, k)
    assert metrics["steps"] == 3 and metrics["wall_s"] > 0
    # train.bf16=auto: bf16 autocast exactly where this machine does bf16 natively
    from ttp_rl.train.precision import resolve_precision

    here = resolve_precision("auto")
    assert metrics["precision"]["requested"] == "auto"
    assert metrics["precision"]["precision"] == here.name
    assert metrics["precision"]["native_bf16"] is here.native_bf16
    assert (run_dir / "checkpoints" / "step_00000003" / "model.safetensors").exists()
    assert (run_dir / "logs").exists()


@pytest.mark.parametrize(("native", "expected"), [("0", "fp32"), ("1", "bf16")])
def test_auto_precision_follows_native_bf16(dataset, tmp_path, native, expected):
    """The hardware answer forced both ways: without native bf16 (as on an AVX2-only CPU) auto
    trains and validates in fp32, with it in bf16; the log and metrics.json say which and why."""
    run_dir = tmp_path / "run"
    proc = _run([f"data.path={dataset}", f"run_dir={run_dir}", "train.steps=1",
                 "train.checkpoint_every=0", *SMALL], env={"TTP_RL_NATIVE_BF16": native})
    p = json.loads((run_dir / "metrics.json").read_text())["precision"]
    assert p["precision"] == expected and p["requested"] == "auto"
    assert p["native_bf16"] is (native == "1")
    assert f"TTP_RL_NATIVE_BF16={native}" in p["reason"] and p["capability"] and p["cpu"]
    assert f"precision {expected}" in proc.stdout + proc.stderr


def test_time_budget_sizes_the_steps(dataset, tmp_path):
    """A budget the configured steps cannot fit: the probe's measured figures pick fewer (the
    minimum 50 here), logged and in metrics.json; the schedule and the final score use them."""
    run_dir = tmp_path / "run"
    proc = _run([f"data.path={dataset}", f"run_dir={run_dir}", "train.steps=60",
                 "train.time_budget_s=1", "train.checkpoint_every=0", *SMALL])
    metrics = json.loads((run_dir / "metrics.json").read_text())
    b = metrics["budget"]
    assert metrics["steps"] == b["steps"] == 50 and b["requested_steps"] == 60
    assert b["budget_s"] == 1 and b["step_s"] > 0 and b["eval_s"] > 0
    assert "50 steps instead" in b["reason"] and "steps: 60 steps at" in proc.stdout + proc.stderr
    assert metrics["final"]["mpjpe"] > 0  # the final validation ran at the sized last step


@pytest.mark.slow
def test_compiled_training_forward(dataset, tmp_path):
    """The default train.compile=true: the compiled forward trains, and the checkpoint keeps the
    eager model's parameter names (it loads into a fresh policy)."""
    run_dir = tmp_path / "run"
    args = [f"data.path={dataset}", f"run_dir={run_dir}", "train.steps=2", "train.eval_every=0",
            "train.checkpoint_every=0", *SMALL, "train.compile=true"]
    _run(args)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["steps"] == 2 and metrics["last_train"]["loss_action"] > 0
    saved = _weights(run_dir, 2)
    from ttp_rl.modules import make_ttp_policy

    fresh = make_ttp_policy(_recipe()._model_config(_compose(args)))
    assert set(saved) == set(fresh.state_dict())


def test_resume_after_kill_reproduces_uninterrupted_parameters(dataset, tmp_path):
    common = [f"data.path={dataset}", "train.steps=6", "train.checkpoint_every=2",
              "train.eval_every=0", *SMALL]
    full = tmp_path / "full"
    _run([*common, f"run_dir={full}"])

    cut = tmp_path / "cut"
    proc = subprocess.Popen([sys.executable, str(RECIPE), *common, f"run_dir={cut}"], cwd=ROOT,
                            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 500
    while not (cut / "checkpoints" / "step_00000002").exists():
        assert proc.poll() is None, "the run ended before its first checkpoint"
        assert time.monotonic() < deadline
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)  # no clean-up, as a crash or an OOM kill
    proc.wait()
    assert not (cut / "metrics.json").exists()
    _run([*common, f"run_dir={cut}", "resume=true"])
    a, b = _weights(full, 6), _weights(cut, 6)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert json.loads((cut / "metrics.json").read_text())["resumed_from"] in (2, 4)


def test_resume_with_another_model_config_is_refused(dataset, tmp_path):
    run_dir = tmp_path / "run"
    _run([f"data.path={dataset}", f"run_dir={run_dir}", "train.steps=1", *SMALL])
    proc = _run([f"data.path={dataset}", f"run_dir={run_dir}", "train.steps=2", "resume=true",
                 "model.mpg=false", *SMALL], check=False)
    assert proc.returncode != 0
    assert "another model config" in proc.stderr and "mpg" in proc.stderr


def test_torchrun_two_processes(dataset, tmp_path):
    """Two ranks train and validate together: each scores one of the 2 validation batches and
    the sums are all-reduced, so the noise-free baselines equal one process's on both batches.
    Two micro-batches a step (the first backward under DDP's no_sync, the second all-reduced),
    every layer recomputed in the backward (activation checkpointing)."""
    run_dir = tmp_path / "ddp"
    args = [f"data.path={dataset}", "train.steps=2", *SMALL, "eval.batches=2", "train.accumulate=2",
            "train.activation_checkpointing=true"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           str(RECIPE), f"run_dir={run_dir}", *args]
    proc = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-5000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["steps"] == 2
    _run([f"run_dir={tmp_path / 'one'}", *args])
    one = json.loads((tmp_path / "one" / "metrics.json").read_text())
    for key in ("mpjpe_hold", "tactile_error_last_reading"):  # no sampling noise in these
        assert metrics["initial"][key] == pytest.approx(one["initial"][key], rel=1e-5), key


@pytest.mark.parametrize("argv", [["model.mgp=false"], ["train.step=3"]])
def test_wrong_config_key_suggests_the_right_one(argv):
    proc = _run(argv, check=False, timeout=120)
    assert proc.returncode != 0
    assert "did you mean" in proc.stderr


def test_missing_dataset_path(tmp_path):
    proc = _run([f"data.path={tmp_path / 'nope'}", f"run_dir={tmp_path / 'r'}"], check=False)
    assert proc.returncode != 0 and "no such directory" in proc.stderr


def _compose(overrides):
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        return compose(config_name="pretrain_bc", overrides=overrides)


def _recipe():
    sys.path.insert(0, str(ROOT / "recipes"))
    import pretrain_bc

    return pretrain_bc


def test_ablation_switches_change_the_model(dataset):
    from ttp_rl.data.samples import TactileChunkDataset
    from ttp_rl.modules import make_ttp_policy

    recipe = _recipe()
    base = recipe._model_config(_compose(["model.width=96", "model.expert_width=96", "model.depth=1"]))
    no_mpg = recipe._model_config(_compose(["model.mpg=false", "model.width=96",
                                            "model.expert_width=96", "model.depth=1"]))
    no_tac = recipe._model_config(_compose(["model.tactile_expert=false", "model.width=96",
                                            "model.expert_width=96", "model.depth=1"]))
    assert base.mpg and base.tactile_expert and not no_mpg.mpg and not no_tac.tactile_expert

    def names(cfg):
        return {n for n, _ in make_ttp_policy(cfg).named_parameters()}

    def count(cfg):
        return sum(p.numel() for p in make_ttp_policy(cfg).parameters())

    full = names(base)
    assert any(".gate." in n for n in full) and not any(".gate." in n for n in names(no_mpg))
    # "w/o tac-pred" leaves the tactile expert out of the composition: all its weights go
    assert any(n.startswith("experts.tactile.") for n in full)
    assert not any(n.startswith("experts.tactile.") for n in names(no_tac))
    assert count(no_tac) < count(base) - count(no_tac) // 10

    def episodes(fraction):
        ds = TactileChunkDataset(dataset, chunk=8, history=2, stride=2, split="train",
                                 val_fraction=0.2, fraction=fraction)
        return set(ds.episodes)

    assert len(episodes(0.25)) < len(episodes(1.0)) and episodes(0.25) <= episodes(1.0)


@pytest.mark.slow
def test_piped_output_says_what_the_run_does_at_least_every_15_s(dataset, tmp_path):
    """A newcomer's run with its output piped (CI, `| tee`): no silence over 15 s, from the
    launch to the exit, through compilation, validation and training."""
    args = [f"data.path={dataset}", f"run_dir={tmp_path / 'run'}", "train.steps=300",
            *[a for a in SMALL if a != "train.log_every=1"], "train.compile=true"]
    env = {k: v for k, v in _env().items() if not k.startswith("TTP_RL_PROGRESS")}
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, str(RECIPE), *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stamped = [(time.monotonic() - t0, line.rstrip()) for line in proc.stdout]
    assert proc.wait(timeout=600) == 0, "\n".join(line for _, line in stamped[-40:])
    times = [0.0] + [t for t, _ in stamped] + [time.monotonic() - t0]
    gaps = [(b - a, i) for i, (a, b) in enumerate(zip(times, times[1:]))]
    worst, at = max(gaps)
    context = "\n".join(f"{t:6.1f} {line[:140]}" for t, line in stamped[max(0, at - 3):at + 2])
    assert worst <= 15.0, f"{worst:.1f} s without a line before:\n{context}"
    text = "\n".join(line for _, line in stamped)
    for phase in ("compiling the training forward", "validation at step 0: started",
                  "train: started (300 steps)", "validation at step 300: done"):
        assert phase in text, phase
    began = next(t for t, line in stamped if "train: started" in line)
    ended = next(t for t, line in stamped if "train: done" in line)
    periodic = [line for t, line in stamped if began < t < ended and "train: " in line]
    # one line per 10 s of training (the default interval), each with its rate and ETA
    assert len(periodic) >= int((ended - began) // 10.5), text
    assert all("steps/s, ETA" in line for line in periodic), periodic


@pytest.mark.slow
def test_a_native_dataset_with_its_embodiment_file(tmp_path):
    """data.path in a robot's native units + data.embodiment=<file> + data.tactile: mapped on
    the fly (no converted copy), trained on."""
    sys.path.insert(0, str(ROOT))
    from tests.data.native_lerobot import arm_hand_source

    src, _, emb_file = arm_hand_source(tmp_path, lengths=(30, 34, 28), name="test_pretrain_arm")
    run_dir = tmp_path / "run"
    _run([f"data.path={src}", f"data.embodiment={emb_file}",
          "+data.tactile.right=observation.tactile.grid", f"run_dir={run_dir}", "train.steps=2",
          "data.val_fraction=0.34", *SMALL])
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["steps"] == 2 and metrics["train_samples"] > 0
    assert not (src / "observation.state_mask").exists() and not list(src.rglob("*.yaml"))
