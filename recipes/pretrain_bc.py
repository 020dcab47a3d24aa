"""Tactile pre-training of TTP: the project's main job.

    python recipes/pretrain_bc.py                                   # embedded default, tiny model
    python recipes/pretrain_bc.py model.mpg=false                   # ablation "w/o MPG"
    python recipes/pretrain_bc.py model.tactile_expert=false        # ablation "w/o tac-pred"
    python recipes/pretrain_bc.py data.fraction=0.25                # data-scaling ablation
    python recipes/pretrain_bc.py data.path=/my/lerobot/dataset     # your own data
    python recipes/pretrain_bc.py data.path=/my/native data.embodiment=my_robot.yaml  # native units
    python recipes/pretrain_bc.py run_dir=outputs/x resume=true     # continue a killed run
    torchrun --nproc_per_node=2 recipes/pretrain_bc.py run_dir=outputs/ddp

The recipe only builds objects from the Hydra config (recipes/config/pretrain_bc.yaml); the
training loop is :func:`ttp_rl.train.trainer.train`, the metrics
:func:`ttp_rl.eval.pretrain.evaluate_pretraining`. The run directory receives ``metrics.json``
(``initial`` / ``final`` validation metrics, ``test``: the held-out test split's with
``data.test_fraction > 0``, ``steps``, ``wall_s``), ``train.csv``-style logs,
checkpoints (safetensors + JSON) and Hydra's config.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import sys
import time
from pathlib import Path

_T_START = time.perf_counter()  # the run's wall clock starts here, before the heavy imports

# Spinning OpenMP threads fight each other on a shared 2-core CPU: let idle threads sleep. Must be
# set before torch is imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import hydra  # noqa: E402
import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _config_check import check_overrides  # noqa: E402
from _user_data import checked_dataset, native_mapping  # noqa: E402

log = logging.getLogger("pretrain_bc")
#: at most this share of train.time_budget_s goes to validation; a slower machine validates on
#: fewer of the eval.batches (the same first batches at every evaluation, so still paired)
EVAL_SHARE = 0.25
CONFIG_DIR = Path(__file__).resolve().parent / "config"
MOTION_KEYS = ("mpjpe", "pa_mpjpe", "mpjae", "pa_mpjae", "mpjpe_hold", "tactile_error",
               "tactile_error_last_reading")


def _dataset_root(cfg: DictConfig) -> Path:
    from ttp_rl.data.corpus import ensure_corpus

    if cfg.data.path is None:  # the embedded corpus of data.mix
        return ensure_corpus(dict(cfg.data.mix), cache_dir=cfg.data.cache_dir)
    return checked_dataset(cfg.data)


def _model_config(cfg: DictConfig):
    from ttp_rl.train.pretrained import config_from_recipe

    return config_from_recipe(OmegaConf.to_container(cfg, resolve=True))


def _summary(initial: dict, final: dict, steps: int, wall_s: float) -> str:
    rows = [f"{'metric':<28}{'step 0':>12}{f'step {steps}':>14}"]
    for k in MOTION_KEYS:
        a, b = initial.get(k), final.get(k)
        fa = f"{a:12.4f}" if isinstance(a, float) else f"{'-':>12}"
        fb = f"{b:14.4f}" if isinstance(b, float) else f"{'-':>14}"
        rows.append(f"{k:<28}{fa}{fb}")
    rows.append(f"{'wall time (s)':<28}{'':>12}{wall_s:14.1f}")
    return "\n".join(rows)


def _fit_steps(cfg: DictConfig, *, policy, loss, batches, val_loader, precision, info, run_dir,
               test_batches: int = 0):
    """``train.steps``, or fewer where they would overrun ``train.time_budget_s`` here: one
    training step and one validation sampling call are timed (no optimiser step, the RNG
    restored, so the run is the same as without the probe). ``test_batches``: the test split's
    batches scored once at the end (their sampling counted in the budget too). A resumed run
    keeps its steps."""
    from ttp_rl.progress import Progress
    from ttp_rl.train.budget import StepBudget, fit_steps, probe_seconds
    from ttp_rl.train.checkpoint import checkpoint_state, latest_checkpoint
    from ttp_rl.train.trainer import LossForward

    t, e = cfg.train, cfg.eval
    latest = latest_checkpoint(run_dir / "checkpoints") if cfg.resume else None
    if latest is not None:  # the schedule was built for the original steps: keep them
        saved = checkpoint_state(latest).get("extra_state", {}).get("budget")
        if saved is not None:
            log.info("steps: %d, as the run being resumed was sized", saved["steps"])
            return StepBudget(**saved)
    if t.time_budget_s is None or latest is not None:
        return fit_steps(max_steps=t.steps, budget_s=None, elapsed_s=0.0, step_s=0.0, eval_s=0.0)
    budget = None
    if info.is_main:
        forward = LossForward(loss)
        train_batch = next(iter(batches(0))).to(info.device)
        val_batch = next(iter(val_loader)).to(info.device)

        def train_step():
            with precision.autocast():
                total, _ = forward(train_batch)
            total.backward()
            policy.zero_grad(set_to_none=True)

        def sample():
            with torch.no_grad(), precision.autocast():
                policy(val_batch.clone(False))

        # warm-up: the compiled forward compiles here (once: training reuses it)
        what = ("compiling the training forward and timing a step" if t.compile
                else "timing a training step")
        with Progress(what, expected="about 75 s on a cold cache" if t.compile else None):
            # one optimisation step is train.accumulate micro-batches
            step_s = probe_seconds(train_step, warmup=1, repeats=2) * int(t.accumulate)
        policy.eval()
        with Progress("timing a validation sample"):
            sample_s = probe_seconds(sample, warmup=0, repeats=1)
        policy.train()
        n_evals = 2 + ((t.steps - 1) // t.eval_every if t.eval_every else 0)
        per_batch_s = n_evals * e.num_samples * sample_s  # one validation batch, every evaluation
        eval_batches = min(e.batches, len(val_loader))
        note = ""
        n = max(1, int(EVAL_SHARE * t.time_budget_s // per_batch_s))
        if n < eval_batches:  # a slow machine
            note = (f"; validation on {n} of {eval_batches} batches (all {eval_batches} would take "
                    f"{eval_batches * per_batch_s:.0f} s, over {EVAL_SHARE:.0%} of the budget)")
            eval_batches = n
        test_s = test_batches * e.num_samples * sample_s  # the held-out test split, once
        budget = fit_steps(max_steps=t.steps, budget_s=float(t.time_budget_s),
                           elapsed_s=time.perf_counter() - _T_START, step_s=step_s,
                           eval_s=eval_batches * per_batch_s + test_s)
        budget = dataclasses.replace(budget, eval_batches=eval_batches, reason=budget.reason + note)
        log.info("steps: %s", budget.reason)
    if info.distributed:
        obj = [budget]
        torch.distributed.broadcast_object_list(obj, src=0)
        budget = obj[0]
    return budget


def run(cfg: DictConfig) -> dict:
    """Pre-train from a composed config; returns the metrics.json content."""
    t0 = time.perf_counter()

    from ttp_rl.data.normalization import fit_chunk_normalizer, fit_state_normalizer
    from ttp_rl.data.samples import TactileChunkDataset, collate_batch, make_dataloader
    from ttp_rl.eval.pretrain import HUMAN_EMBODIMENT, evaluate_pretraining
    from ttp_rl.hand import make_hand_model
    from ttp_rl.modules import make_ttp_policy
    from ttp_rl.objectives.flow_matching import FlowMatchingLoss
    from ttp_rl.spaces.delta import StateActionTransform
    from ttp_rl.train.checkpoint import seed_rngs
    from ttp_rl.train.data_order import ResumableBatchOrder
    from ttp_rl.train.distributed import init_distributed, shutdown_distributed
    from ttp_rl.train.precision import resolve_precision
    from ttp_rl.train.trainer import TrainingDiverged, train, warmup_cosine

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    info = init_distributed(device=cfg.device)
    run_dir = Path(cfg.run_dir)
    if info.distributed:  # every rank uses rank 0's run_dir (${now} may differ by a second)
        obj = [str(run_dir)]
        torch.distributed.broadcast_object_list(obj, src=0)
        run_dir = Path(obj[0])
    run_dir.mkdir(parents=True, exist_ok=True)
    precision = resolve_precision(cfg.train.bf16, device=info.device)
    log.info("precision %s: %s", precision.name, precision.reason)
    seed_rngs(cfg.seed + info.rank)  # torch, Python, NumPy
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)

    root = _dataset_root(cfg) if info.is_main or not info.distributed else None
    if info.distributed:
        obj = [str(root) if root is not None else None]
        torch.distributed.broadcast_object_list(obj, src=0)
        root = Path(obj[0])
    d = cfg.data
    common = dict(chunk=d.chunk, history=d.history, stride=d.stride, val_fraction=d.val_fraction,
                  test_fraction=float(d.test_fraction), seed=cfg.seed, native=native_mapping(d) if d.path is not None else None)
    config = _model_config(cfg)
    size = (config.image_size, config.image_size)
    train_ds = TactileChunkDataset(root, split="train", fraction=d.fraction, image_size=size, **common)
    norms = {"state": fit_state_normalizer(train_ds, mode=d.normalization),
             "action": fit_chunk_normalizer(train_ds, mode=d.normalization, delta=d.delta_actions,
                                            max_samples=4096, seed=cfg.seed)[0]}
    transform = StateActionTransform(state_normalizer=norms["state"],
                                     action_normalizer=norms["action"], delta=d.delta_actions)
    train_ds.normalizer = transform
    val_ds = TactileChunkDataset(root, split="val", image_size=size, normalizer=transform, **common)
    test_ds = None  # the held-out test split (data.test_fraction > 0), scored once at the end
    if d.test_fraction:
        test_ds = TactileChunkDataset(root, split="test", image_size=size, normalizer=transform,
                                      **common)
    log.info("data %s: %d train / %d val / %d test samples", root, len(train_ds), len(val_ds),
             len(test_ds) if test_ds is not None else 0)

    policy = make_ttp_policy(config).to(info.device)
    if cfg.train.activation_checkpointing:  # before compiling: the switch is read at trace time
        log.info("activation checkpointing: %s", policy.set_activation_checkpointing(True))
    if cfg.train.compile:  # the training forward only; sampling (validation) stays eager
        policy.velocity_values = torch.compile(policy.velocity_values, dynamic=False)
    loss = FlowMatchingLoss(policy, lambda_act=cfg.train.lambda_act,
                            lambda_tac=cfg.train.lambda_tac,
                            time_distribution=config.time_distribution,
                            tactile_weighting=cfg.train.tactile_weighting)
    t = cfg.train
    # fused AdamW: one kernel per step (3.6x faster than the loop version on this CPU)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=t.lr, weight_decay=t.weight_decay,
                                  fused=True)
    hands = {side: make_hand_model(side, mano_dir=cfg.hand.mano_dir).to(info.device)
             for side in ("right", "left")}
    val_loader = make_dataloader(val_ds, batch_size=cfg.eval.batch_size, shuffle=False,
                                 num_workers=0)

    rerun_log = None
    if cfg.log.rerun and info.is_main:
        from ttp_rl.viz import RerunLogger

        rerun_log = RerunLogger(path=run_dir / "rerun" / "val.rrd", application_id="pretrain_bc")

    # the validation metrics score human hand motion and touch (ttp_rl/eval/pretrain.py): a
    # robot-only dataset (data.embodiment) trains without them
    human = HUMAN_EMBODIMENT in val_ds.embodiments
    if not human:
        log.info("validation: no %s episode among the validation episodes; the human-hand "
                 "metrics are not computed (training only)", HUMAN_EMBODIMENT)

    def score(loader, *, max_batches, progress: str, shard: bool = True) -> dict:
        torch.manual_seed(cfg.eval.seed)  # under fork_rng: the same noise at every evaluation
        # sampling in training's precision (bf16 2x faster on AMX; the scores agree to 3 digits)
        with precision.autocast():
            return evaluate_pretraining(policy=policy, batches=loader,
                                        state_normalizer=norms["state"],
                                        action_normalizer=norms["action"], hands=hands,
                                        max_batches=max_batches, delta_actions=d.delta_actions,
                                        num_samples=cfg.eval.num_samples,
                                        progress=progress if info.is_main else None,
                                        rank=info.rank if shard else 0,
                                        world_size=info.world_size if shard else 1)

    def evaluate(step: int) -> dict:
        if not human:
            return {}
        metrics = score(val_loader, max_batches=sized.eval_batches or cfg.eval.batches,
                        progress=f"validation at step {step}")
        if rerun_log is not None and info.is_main:  # the first batch's predictions, on the hands
            from ttp_rl import keys
            from ttp_rl.spaces.delta import delta_dims
            from ttp_rl.viz import log_predictions

            out = policy(next(iter(val_loader)).to(info.device))
            emb = out.get(keys.EMBODIMENT_KEY)
            state_raw = norms["state"].denormalize(out.get(keys.STATE_KEY), emb)
            dims = delta_dims(out.get(keys.ACTION_MASK_KEY), out.get(keys.STATE_MASK_KEY))
            for key in (keys.ACTION_SAMPLE_KEY, keys.ACTION_CHUNK_KEY):  # absolute, raw units
                out.set(key, transform.restore_chunk(out.get(key), state_raw=state_raw,
                                                     embodiment_id=emb, dims=dims))
            out.set(keys.STATE_KEY, state_raw)
            if keys.TACTILE_SAMPLE_KEY in out.keys(include_nested=True):
                # shown on the readings' range, as scored (ttp_rl.eval.pretrain)
                out.set(keys.TACTILE_SAMPLE_KEY, out.get(keys.TACTILE_SAMPLE_KEY).clamp(0.0, 1.0))
            log_predictions(rerun_log, out, step=step)
        return metrics

    def batches(start: int):
        order = ResumableBatchOrder(num_samples=len(train_ds), batch_size=t.batch_size,
                                    seed=cfg.seed, rank=info.rank, world_size=info.world_size,
                                    start_batch=start)
        return torch.utils.data.DataLoader(train_ds, batch_sampler=order, collate_fn=collate_batch,
                                           num_workers=d.num_workers,
                                           generator=torch.Generator().manual_seed(cfg.seed))

    n_test = 0  # the test split's batches scored at the end (human samples only are scored)
    if test_ds is not None and human:
        n_test = -(-len(test_ds) // cfg.eval.batch_size)
        n_test = min(n_test, cfg.eval.test_batches or n_test)
    sized = _fit_steps(cfg, policy=policy, loss=loss, batches=batches, val_loader=val_loader,
                       precision=precision, info=info, run_dir=run_dir, test_batches=n_test)
    saved_model = OmegaConf.to_container(cfg.model, resolve=True)

    def check_compatible(saved: dict) -> None:
        old = saved.get("model")
        if old is not None and old != saved_model:
            diff = {k: (old.get(k), saved_model.get(k)) for k in saved_model
                    if old.get(k) != saved_model.get(k)}
            raise SystemExit(f"{run_dir}: its checkpoint was trained with another model config "
                             f"(field: (checkpoint, now)) {diff}; use a new run_dir or the same config")

    logger = None
    if info.is_main:
        from torchrl.record.loggers import get_logger

        logger = get_logger(cfg.log.backend, logger_name=str(run_dir), experiment_name="logs")
    extra = {f"normalizer.state.{k}": v for k, v in norms["state"].state_dict().items()}
    extra.update({f"normalizer.action.{k}": v for k, v in norms["action"].state_dict().items()})
    scheduler = warmup_cosine(optimizer, total_steps=sized.steps, warmup_ratio=t.warmup_ratio)
    try:
        result = train(
            model=policy, loss_module=loss, optimizer=optimizer, scheduler=scheduler,
            batches=batches, total_steps=sized.steps, dist_info=info, grad_clip=t.grad_clip,
            autocast_dtype=precision.dtype, run_dir=run_dir,
            checkpoint_every=t.checkpoint_every, eval_every=t.eval_every, evaluate=evaluate,
            log_every=t.log_every, logger=logger, resume=cfg.resume,
            extra_tensors=lambda: extra,
            extra_state={"model": saved_model, "config": OmegaConf.to_container(cfg, resolve=True),
                         "ttp_config": dataclasses.asdict(config), "budget": sized.as_dict()},
            check_compatible=check_compatible, find_unused_parameters=t.find_unused_parameters,
            check_finite_every_step=t.check_finite_every_step, accumulate=int(t.accumulate),
            eval_on_all_ranks=True,  # each rank scores its share of the validation batches
        )
    except TrainingDiverged as e:
        raise SystemExit(f"training stopped: {e}") from None
    finally:
        shutdown_distributed()
        if rerun_log is not None:
            rerun_log.close()
    if not info.is_main:
        return {}
    test = None
    if test_ds is not None and human:  # the final model on the held-out test episodes
        test = score(make_dataloader(test_ds, batch_size=cfg.eval.batch_size, shuffle=False,
                                     num_workers=0),
                     max_batches=cfg.eval.test_batches, progress="test",
                     shard=False)  # rank 0 alone: the process group is shut down by now
    evals = {e["step"]: e for e in result.evals}
    initial = {k: v for k, v in evals.get(0, {}).items() if k != "step"}
    final = {k: v for k, v in evals.get(sized.steps, {}).items() if k != "step"}
    metrics = {
        "initial": initial, "final": final, "test": test, "steps": result.steps,
        "wall_s": time.perf_counter() - t0, "process_wall_s": time.perf_counter() - _T_START,
        "train_wall_s": result.wall_s, "budget": sized.as_dict(),
        "resumed_from": result.resumed_from,
        "dataset": str(root), "train_samples": len(train_ds), "val_samples": len(val_ds),
        "test_samples": len(test_ds) if test_ds is not None else 0,
        "precision": precision.as_dict(),
        "last_train": result.history[-1] if result.history else None,
        "checks": {
            "mpjpe_ratio": final.get("mpjpe", float("nan")) / initial["mpjpe"] if initial else None,
            "beats_hold": final.get("mpjpe", float("inf")) < final.get("mpjpe_hold", float("-inf")),
            "beats_last_reading": final.get("tactile_error", float("inf"))
            < final.get("tactile_error_last_reading", float("-inf")),
        },
    }
    tmp = run_dir / "metrics.json.tmp"
    tmp.write_text(json.dumps(metrics, indent=2))
    os.replace(tmp, run_dir / "metrics.json")
    print(_summary(initial, final, result.steps, metrics["wall_s"]))
    print(f"run directory: {run_dir}")
    return metrics


@hydra.main(config_path="config", config_name="pretrain_bc", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    run(cfg)


if __name__ == "__main__":
    check_overrides(sys.argv[1:], CONFIG_DIR / "pretrain_bc.yaml")
    main()
