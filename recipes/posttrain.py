"""Post-training of TTP on any registered simulated task, evaluated ID and OOD.

    python recipes/posttrain.py task=SoftHard                  # pre-trained init (init=auto)
    python recipes/posttrain.py task=SoftHard tactile=false    # the tactile-blind variant
    python recipes/posttrain.py task=PlugIn init=none          # "w/o pre-training"
    python recipes/posttrain.py task=PlugIn task.env.clearance=2.0e-4

One config per task under ``recipes/config/task/`` (its camera, episode length, the task's and
the expert's keyword arguments, demo and evaluation episode counts); the task's declaration
(:func:`ttp_rl.envs.tasks.get_task`) gives its splits, instruction, expert and metrics. The
recipe reads the config and calls the library: the expert's demos, cached
(:func:`ttp_rl.envs.demo_cache.ensure_demos`), a TTP policy initialised from a pre-training
checkpoint (:mod:`_posttrain_init`, :func:`ttp_rl.train.pretrained.load_pretrained`), the
training loop :func:`ttp_rl.train.trainer.train` with the paper's post-training settings
(real-robot column: chunk 24, history 4, stride 4), and
:func:`ttp_rl.envs.evaluate.evaluate_policy` of the env actor
(:func:`ttp_rl.envs.actor.make_env_actor`) on the ID and OOD splits.
``<run_dir>/metrics.json`` holds ``id_success``, ``ood_success``, ``expert_id_success``,
``expert_ood_success``, ``episodes_per_split``, ``wall_s``, ``metrics`` / ``expert_metrics``
(the task's ``info`` metrics per split with intervals; ``metric`` names the first, e.g.
``peeled_cm``, which the printed summary shows) and the details (init, intervals,
demo cache, evaluation). The final checkpoint ``<run_dir>/checkpoints/step_<N>/`` (safetensors +
JSON) is a self-contained policy: its weights, ``ttp_config``, the normalisers' statistics and
the env actor's settings (``extra_state.env_actor``: task, tactile or blind, replan interval,
delta dims, the evaluation env's keyword arguments; :mod:`ttp_rl.envs.checkpoint_policy`), so
``python -m ttp_rl.envs.evaluate TASK --policy <run_dir>`` evaluates it again.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _config_check import check_overrides  # noqa: E402
from _posttrain_init import resolve_init  # noqa: E402
from _user_data import checked_dataset, native_mapping  # noqa: E402

log = logging.getLogger("posttrain")
CONFIG_DIR = Path(__file__).resolve().parent / "config"

#: unified slots whose action chunk is learnt relative to the current state (openpi-style delta
#: actions): the chunk of absolute tcp targets becomes small offsets from the current pose.
DELTA_SLOTS = ("eef_position", "eef_rotation")
#: the action normaliser's scale for dims constant in every demo (the closed gripper): a sample's
#: error there is scaled down by this instead of passing through at scale 1 (logged).
CONSTANT_DIM_SCALE = 1.0e-3


def env_kwargs(task: DictConfig, *, rgb: bool, history: int, stride: int,
               max_episode_steps: int | None = None) -> dict:
    """Keyword arguments of :func:`ttp_rl.envs.transforms.make_tactile_env` for the task
    (``max_episode_steps``: the evaluation's episode length, ``None``: the task's)."""
    env = OmegaConf.to_container(task.env, resolve=True) if task.get("env") else {}
    if rgb:
        env["sensor_configs"] = {"width": int(task.camera_size), "height": int(task.camera_size)}
    steps = int(task.max_episode_steps if max_episode_steps is None else max_episode_steps)
    return {"obs_mode": "rgb" if rgb else "state", "history_length": history,
            "history_stride": stride, "max_episode_steps": steps, "env_kwargs": env}


def _expert_kwargs(task: DictConfig) -> dict:
    return OmegaConf.to_container(task.expert, resolve=True) if task.get("expert") else {}


def model_config(cfg: DictConfig):
    """The post-training TTPConfig (the tactile-blind variant has no MPG nor tactile expert)."""
    from ttp_rl.modules import get_config

    m = cfg.model
    return get_config(m.preset, mpg=bool(cfg.tactile), tactile_expert=bool(cfg.tactile),
                      tactile_residual=m.tactile_residual, num_denoise_steps=m.num_denoise_steps,
                      max_text_len=m.max_text_len,
                      time_distribution=m.time_distribution, understanding=m.understanding,
                      vlm_path=m.vlm_path, chunk=cfg.data.chunk, history=cfg.data.history)


def delta_dims(enabled: bool) -> torch.Tensor:
    """bool ``[200]``: the unified dims of :data:`DELTA_SLOTS` (none when disabled), for
    :func:`ttp_rl.spaces.delta.to_delta` / :func:`~ttp_rl.spaces.delta.from_delta`. Only the
    eef pose is made relative here: the hand / gripper command stays absolute."""
    from ttp_rl.spaces.action import slot

    mask = torch.zeros(200, dtype=torch.bool)
    if enabled:
        for n in DELTA_SLOTS:
            mask[slot(n)] = True
    return mask


def _fit_chunk_normalizer(ds, dims: torch.Tensor, mode: str):
    """Fit the action normaliser on the training chunks (as the loss sees them: deltas on
    ``dims``, padded steps excluded); constant dims get :data:`CONSTANT_DIM_SCALE`."""
    from ttp_rl.data.normalization import fit_chunk_normalizer

    norm, x, m, e = fit_chunk_normalizer(ds, mode=mode, delta=dims)
    used = m.any(0)
    span = torch.where(m, x, torch.nan)
    const = used & ((span.nan_to_num(-torch.inf).amax(0) - span.nan_to_num(torch.inf).amin(0))
                    < 1e-6)
    if const.any():
        for emb in torch.unique(e).tolist():
            norm.scale[emb, const] = CONSTANT_DIM_SCALE
        log.info("action dims %s are constant in the demos: held at their value (scale %g)",
                 torch.nonzero(const).reshape(-1).tolist(), CONSTANT_DIM_SCALE)
    return norm


def _fit_train_steps(cfg: DictConfig, *, policy, loss, batches, precision, device):
    """``train.steps``, or fewer where the optimisation would overrun ``train.time_budget_s``
    (seconds of training alone; ``null``: no budget): a batch's loading and one forward +
    backward are timed (no optimiser step, the RNG restored, so the run is the same as without
    the probe)."""
    from ttp_rl.train.budget import fit_steps, probe_seconds
    from ttp_rl.train.trainer import LossForward

    t = cfg.train
    if t.get("time_budget_s") is None:
        return fit_steps(max_steps=t.steps, budget_s=None, elapsed_s=0.0, step_s=0.0, eval_s=0.0)
    forward = LossForward(loss)
    with torch.random.fork_rng(devices=[]):
        loader = iter(batches(0))
        batch = next(loader).to(device)
        load_s = probe_seconds(lambda: next(loader), warmup=0, repeats=2)

    def train_step():
        with precision.autocast():
            total, _ = forward(batch)
        total.backward()
        policy.zero_grad(set_to_none=True)

    # one optimisation step is train.accumulate micro-batches
    step_s = (probe_seconds(train_step, warmup=1, repeats=2) + load_s) * int(t.accumulate)
    budget = fit_steps(max_steps=t.steps, budget_s=float(t.time_budget_s), elapsed_s=0.0,
                       step_s=step_s, eval_s=0.0)
    log.info("steps: %s", budget.reason)
    return budget


def _rate(report: dict, split: str) -> float | None:
    split = report["splits"].get(split)
    return None if split is None else float(split["success_rate"]["mean"])


def _summary(m: dict) -> str:
    def row(name, a, b):
        fmt = lambda v: f"{'-':>10}" if v is None else f"{v:10.2f}"  # noqa: E731
        return f"{name:<22}{fmt(a)}{fmt(b)}"

    def mean(who, split):  # the task's first metric (e.g. peeled_cm), None where absent
        entry = (m.get(f"{who}metrics") or {}).get(split) or {}
        return entry.get(m["metric"], {}).get("mean") if m.get("metric") else None

    rows = [f"{'':<22}{'ID':>10}{'OOD':>10}",
            row("TTP (post-trained)", m["id_success"], m["ood_success"])]
    if m.get("metric"):
        rows.append(row(f"  {m['metric']}", mean("", "id"), mean("", "ood")))
    if m.get("expert_id_success") is not None:
        rows.append(row("scripted expert", m["expert_id_success"], m["expert_ood_success"]))
        if m.get("metric"):
            rows.append(row(f"  {m['metric']}", mean("expert_", "id"), mean("expert_", "ood")))
    rows.append(f"task {m['task']['name']}, episodes per split {m['episodes_per_split']}, init "
                f"{m['init']['mode']}, tactile {m['tactile']}, wall time {m['wall_s']:.0f} s")
    return "\n".join(rows)


def _write_metrics(run_dir: Path, metrics: dict) -> None:
    tmp = run_dir / "metrics.json.tmp"
    tmp.write_text(json.dumps(metrics, indent=2))
    os.replace(tmp, run_dir / "metrics.json")


def run(cfg: DictConfig) -> dict:
    """Post-train and evaluate from a composed config; returns the metrics.json content."""
    t0 = time.perf_counter()
    from ttp_rl import keys
    from ttp_rl.data.normalization import fit_state_normalizer
    from ttp_rl.data.samples import TactileChunkDataset, collate_batch
    from ttp_rl.envs.actor import make_env_actor, mask_tactile
    from ttp_rl.envs.checkpoint_policy import ACTOR_STATE_KEY, actor_state, normalizer_tensors
    from ttp_rl.envs.demo_cache import ensure_demos, expert_report
    from ttp_rl.envs.evaluate import evaluate_policy
    from ttp_rl.envs.tasks import get_task
    from ttp_rl.modules import make_ttp_policy
    from ttp_rl.objectives.flow_matching import FlowMatchingLoss
    from ttp_rl.spaces.delta import to_delta
    from ttp_rl.train.checkpoint import seed_rngs
    from ttp_rl.train.data_order import ResumableBatchOrder
    from ttp_rl.train.distributed import init_distributed
    from ttp_rl.train.precision import resolve_precision
    from ttp_rl.train.pretrained import load_pretrained
    from ttp_rl.train.trainer import TrainingDiverged, train, warmup_cosine

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    info = init_distributed(device=cfg.device)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    seed_rngs(cfg.seed)  # torch, Python, NumPy
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    task, d, t, e = cfg.task, cfg.data, cfg.train, cfg.eval
    try:
        spec = get_task(task.name)
    except KeyError as err:
        raise SystemExit(f"task={task.name!r}: {err.args[0]}") from None

    # 1. initialisation (may run a short pre-training) and demos
    checkpoint, init = resolve_init(cfg)
    t_demo = time.perf_counter()
    own = d.get("path") is not None  # your own robot's dataset: no demos, no simulator
    if own:
        root, reused = checked_dataset(d), True
    else:
        root, reused = ensure_demos(spec.name, episodes=cfg.demos.episodes, seed=cfg.demos.seed,
                                    env_kwargs=env_kwargs(task, rgb=True, history=0, stride=1),
                                    expert_kwargs=_expert_kwargs(task),
                                    cache_dir=cfg.demos.cache_dir)
    demo_s = time.perf_counter() - t_demo

    # 2. data and model
    config = model_config(cfg)
    if not own and config.image_size != task.camera_size:
        raise SystemExit(f"task.camera_size={task.camera_size!r} must equal the model's "
                         f"image_size={config.image_size!r} (frames are not resized in the env)")
    ds = TactileChunkDataset(root, split="train", chunk=d.chunk, history=d.history,
                             stride=d.stride, val_fraction=d.val_fraction,
                             image_size=(config.image_size, config.image_size), seed=cfg.seed,
                             native=native_mapping(d) if own else None)
    dims = delta_dims(bool(d.delta_actions))
    norms = {"state": fit_state_normalizer(ds, mode=d.normalization),
             "action": _fit_chunk_normalizer(ds, dims, d.normalization)}

    def prepare(batch):
        ids, state = batch.get(keys.EMBODIMENT_KEY), batch.get(keys.STATE_KEY)
        chunk = to_delta(batch.get(keys.ACTION_CHUNK_KEY), state, dims)
        batch.set(keys.STATE_KEY, norms["state"].normalize(state, ids))
        batch.set(keys.ACTION_CHUNK_KEY, norms["action"].normalize(chunk, ids))
        return batch if cfg.tactile else mask_tactile(batch)

    ds.normalizer = prepare
    policy = make_ttp_policy(config).to(info.device)
    if t.activation_checkpointing:
        log.info("activation checkpointing: %s", policy.set_activation_checkpointing(True))
    init["load"] = load_pretrained(policy, checkpoint, config=config) if checkpoint else None
    loss = FlowMatchingLoss(policy.velocity_module, lambda_act=t.lambda_act,
                            lambda_tac=t.lambda_tac, time_distribution=config.time_distribution,
                            tactile_weighting=t.tactile_weighting)
    def batches(start: int):
        order = ResumableBatchOrder(num_samples=len(ds), batch_size=t.batch_size, seed=cfg.seed,
                                    start_batch=start)
        return torch.utils.data.DataLoader(ds, batch_sampler=order, collate_fn=collate_batch,
                                           num_workers=0)

    precision = resolve_precision(t.bf16, device=info.device)
    log.info("precision %s: %s", precision.name, precision.reason)
    bf16 = precision.dtype
    sized = _fit_train_steps(cfg, policy=policy, loss=loss, batches=batches, precision=precision,
                             device=info.device)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=t.lr, weight_decay=t.weight_decay)
    scheduler = warmup_cosine(optimizer, total_steps=sized.steps, warmup_ratio=t.warmup_ratio)

    from torchrl.record.loggers import get_logger

    logger = get_logger(cfg.log.backend, logger_name=str(run_dir), experiment_name="logs")
    extra = normalizer_tensors(state_normalizer=norms["state"], action_normalizer=norms["action"])
    # the evaluation env (step 3), also saved with the checkpoint for ttp_rl.envs.evaluate
    kwargs = env_kwargs(task, rgb=True, history=d.history, stride=d.stride,
                        max_episode_steps=e.get("max_episode_steps"))
    # the cameras render only at the policy's queries (the same inputs, much cheaper here)
    kwargs["image_every"] = int(e.replan_interval or d.chunk)
    actor = None if own else actor_state(  # an own robot has no env to act in here
        task=spec.name, embodiment=spec.embodiment, tactile=bool(cfg.tactile),
        replan_interval=e.replan_interval, delta_dims=dims, env_kwargs=kwargs)
    try:
        result = train(model=policy, loss_module=loss, optimizer=optimizer, scheduler=scheduler,
                       batches=batches, total_steps=sized.steps, dist_info=info,
                       grad_clip=t.grad_clip, autocast_dtype=bf16, run_dir=run_dir,
                       log_every=t.log_every, logger=logger, extra_tensors=lambda: extra,
                       check_finite_every_step=t.check_finite_every_step,
                       accumulate=int(t.accumulate),
                       extra_state={"config": OmegaConf.to_container(cfg, resolve=True),
                                    "ttp_config": dataclasses.asdict(config),
                                    ACTOR_STATE_KEY: actor})
    except TrainingDiverged as err:
        raise SystemExit(f"training stopped: {err}") from None
    policy.eval()
    train_metrics = {"steps": result.steps, "wall_s": result.wall_s, "budget": sized.as_dict(),
                     "last": result.history[-1] if result.history else None}
    if own:  # no simulator of the user's robot: trained, not evaluated
        metrics = {"data": {"path": str(root), "native": native_mapping(d), "episodes": len(ds.episodes),
                            "samples": len(ds)},
                   "init": init, "tactile": bool(cfg.tactile), "precision": precision.as_dict(),
                   "train": train_metrics, "evaluated": False,
                   "wall_s": time.perf_counter() - t0}
        _write_metrics(run_dir, metrics)
        print(f"post-trained on {root} ({len(ds.episodes)} episodes, {result.steps} steps; not "
              f"evaluated: no simulator of this robot)\nrun directory: {run_dir}")
        return metrics

    # 3. evaluation, ID and OOD, on unseen episodes
    n = int(e.episodes_per_split)
    t_eval = time.perf_counter()
    on_batch = None
    if cfg.log.rerun:
        from ttp_rl.viz import log_rollout

        logged: dict[str, int] = {}

        def on_batch(split, batch):  # one recording per collected batch of a split
            i = logged[split] = logged.get(split, -1) + 1
            log_rollout(run_dir / "rerun" / f"eval_{split}_{i}.rrd", rollout=batch,
                        jpeg_quality=90)

    report = evaluate_policy(
        lambda: make_env_actor(policy, state_normalizer=norms["state"],
                               action_normalizer=norms["action"], tactile=bool(cfg.tactile),
                               delta_dims=dims, chunk=d.chunk, replan_interval=e.replan_interval,
                               autocast_dtype=bf16),
        splits=spec.splits, episodes=n, seed=e.seed, metrics=spec.metrics, env_kwargs=kwargs,
        out_path=run_dir / "eval_policy.json", on_batch=on_batch)
    eval_s = time.perf_counter() - t_eval
    expert = None
    if e.expert:
        state_kwargs = env_kwargs(task, rgb=False, history=d.history, stride=d.stride,
                                  max_episode_steps=e.get("max_episode_steps"))
        expert = expert_report(spec.name, episodes=n, seed=e.seed, env_kwargs=state_kwargs,
                               expert_kwargs=_expert_kwargs(task), cache_dir=cfg.demos.cache_dir)
    splits = report["splits"]
    metrics = {
        "id_success": _rate(report, "id"), "ood_success": _rate(report, "ood"),
        "expert_id_success": _rate(expert, "id") if expert else None,
        "expert_ood_success": _rate(expert, "ood") if expert else None,
        "episodes_per_split": n, "wall_s": time.perf_counter() - t0,
        "id_interval": splits["id"]["success_rate"],
        "ood_interval": splits["ood"]["success_rate"] if "ood" in splits else None,
        # the task's info metrics per split, with intervals ({split: {name: {mean, low, high, n}}})
        "metric": spec.metrics[0] if spec.metrics else None,
        "metrics": {k: v["metrics"] for k, v in splits.items()},
        "expert_metrics": {k: v["metrics"] for k, v in expert["splits"].items()} if expert
        else None,
        "task": {"name": spec.name, "splits": spec.splits,
                 "env": OmegaConf.to_container(task.env, resolve=True) if task.get("env") else {},
                 "expert": _expert_kwargs(task)},
        "init": init, "tactile": bool(cfg.tactile), "precision": precision.as_dict(),
        "demos": {"path": str(root), "reused": reused, "episodes": len(ds.episodes),
                  "samples": len(ds), "collect_s": demo_s},
        "train": train_metrics,
        "eval_s": eval_s, "eval_seed": int(e.seed), "replan_interval": e.replan_interval,
        "delta_actions": bool(d.delta_actions),
    }
    _write_metrics(run_dir, metrics)
    print(_summary(metrics))
    print(f"run directory: {run_dir}")
    return metrics


@hydra.main(config_path="config", config_name="posttrain", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    run(cfg)


if __name__ == "__main__":
    check_overrides(sys.argv[1:], CONFIG_DIR / "posttrain.yaml")
    main()
