"""Post-training of TTP on the simulated PlugIn task (TactilePlugIn-v1), evaluated ID and OOD.

    python recipes/posttrain_plugin.py                          # pre-trained init (init=auto)
    python recipes/posttrain_plugin.py init=none                # "w/o pre-training"
    python recipes/posttrain_plugin.py tactile=false            # tactile-blind baseline
    python recipes/posttrain_plugin.py init=outputs/pretrain_bc/RUN
    python recipes/posttrain_plugin.py task.clearance=2.0e-4    # tight, paper-like clearance

The recipe builds objects from the Hydra config (recipes/config/posttrain_plugin.yaml): demos of
the scripted touch expert (:class:`ttp_rl.envs.experts.plug_in.PlugInExpert`, collected once into
a cache and reused, with 64x64 base-camera images), a TTP policy initialised from a pre-training
checkpoint (:mod:`_posttrain_init`), the training loop :func:`ttp_rl.train.trainer.train` with the
paper's post-training settings (real-robot column: chunk 24, history 4, stride 4), and
:func:`ttp_rl.envs.evaluate.evaluate_policy` on the ID and OOD splits, receding-horizon chunk
execution (:func:`ttp_rl.envs.transforms.chunked_policy`). ``<run_dir>/metrics.json`` holds
``id_success``, ``ood_success``, ``expert_id_success``, ``expert_ood_success``,
``episodes_per_split``, ``wall_s`` and the details (init, intervals, demo cache, evaluation).
"""

from __future__ import annotations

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
from _posttrain_init import load_pretrained, resolve_init  # noqa: E402

from ttp_rl.spaces.delta import from_delta, to_delta  # noqa: E402

log = logging.getLogger("posttrain_plugin")
CONFIG_DIR = Path(__file__).resolve().parent / "config"
EMBODIMENT = "franka_gripper"
CAMERA = "base_camera"


# -- demonstrations ------------------------------------------------------------------------------
def _cache_root(cache_dir: str | None) -> Path:
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    base = os.environ.get("TTP_RL_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "ttp_rl") / "plugin_demos"


def _task_tag(*, clearance: float, start_offset_yz: float, start_yaw: float,
              expert_noise: float) -> str:
    """The part of a cache name that the task variant and the expert's noise determine."""
    return f"c{clearance:g}-s{start_offset_yz:g}-y{start_yaw:g}-e{expert_noise:g}"


def env_kwargs(*, clearance: float, camera_size: int, max_episode_steps: int, history: int,
               stride: int, rgb: bool, start_offset_yz: float, start_yaw: float) -> dict:
    """Keyword arguments of :func:`ttp_rl.envs.transforms.make_tactile_env` for the task."""
    task = {"clearance": float(clearance), "start_offset_yz": float(start_offset_yz),
            "start_yaw": float(start_yaw)}
    if rgb:
        task["sensor_configs"] = {"width": int(camera_size), "height": int(camera_size)}
    return {"obs_mode": "rgb" if rgb else "state", "history_length": history,
            "history_stride": stride, "max_episode_steps": int(max_episode_steps),
            "env_kwargs": task}


def _episode_frames(ep) -> dict:
    """One collected episode ``[T]`` -> the writer's feature name -> ``[T, ...]`` numpy arrays."""
    from ttp_rl import keys
    from ttp_rl.data import lerobot_format as lf

    tactile = ep.get(keys.TACTILE_KEY).numpy()  # [T, hands, 351]
    mask = ep.get(keys.STATE_MASK_KEY).numpy()  # [T, 200]
    frames = {lf.STATE: ep.get(keys.STATE_KEY).numpy(), lf.STATE_MASK: mask,
              lf.ACTION: ep.get(keys.ACTION_KEY).numpy(), lf.ACTION_MASK: mask,
              lf.TACTILE_AVAILABLE: ep.get(keys.TACTILE_AVAILABLE_KEY).numpy()}
    for i, hand in enumerate(keys.HAND_NAMES):
        frames[lf.TACTILE_BY_HAND[hand]] = tactile[:, i]
    img = ep.get(keys.IMAGE_KEY)[:, 0]  # [T, 3, H, W]: the base camera
    frames[lf.image_feature(CAMERA)] = img.permute(0, 2, 3, 1).contiguous().numpy()  # [T, H, W, 3]
    return frames


def ensure_demos(*, env_id: str, episodes: int, seed: int, clearance: float, camera_size: int,
                 max_episode_steps: int, start_offset_yz: float, start_yaw: float,
                 expert_noise: float, cache_dir: str | None = None) -> tuple[Path, bool]:
    """The expert's demos as a LeRobot dataset, collected on first use; ``(root, reused)``.

    The folder is keyed by task, seed, episode count, clearance, start offsets, the expert's
    estimate noise, camera size and episode limit;
    it is written to a temporary sibling and renamed into place, so a killed run leaves no
    half-written cache.
    """
    import shutil

    from ttp_rl import keys
    from ttp_rl.data import lerobot_format as lf
    from ttp_rl.data.writer import LeRobotWriter
    from ttp_rl.envs.demos import collect_episodes
    from ttp_rl.envs.experts.plug_in import PlugInExpert

    tag = _task_tag(clearance=clearance, start_offset_yz=start_offset_yz, start_yaw=start_yaw,
                    expert_noise=expert_noise)
    name = f"{env_id}-seed{seed}-n{episodes}-{tag}-img{camera_size}-T{max_episode_steps}"
    root = _cache_root(cache_dir) / name
    if (root / lf.INFO_PATH).exists():
        return root, True
    kwargs = env_kwargs(clearance=clearance, camera_size=camera_size, history=0, stride=1,
                        max_episode_steps=max_episode_steps, rgb=True,
                        start_offset_yz=start_offset_yz, start_yaw=start_yaw)
    t0 = time.perf_counter()
    eps = collect_episodes(lambda: PlugInExpert(seed=seed, estimate_noise=expert_noise),
                           env_id=env_id, episodes=episodes, seed=seed, env_kwargs=kwargs)
    if not eps:
        raise RuntimeError(f"{env_id}: the expert succeeded in no episode (seed {seed!r}, "
                           f"clearance {clearance!r}); no demos to train on")
    tmp = root.parent / f".{name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    size = tuple(eps[0].get(keys.IMAGE_KEY).shape[-2:])
    writer = LeRobotWriter(tmp, fps=20, features=lf.tactile_features(cameras={CAMERA: size}),
                           embodiment=EMBODIMENT)
    for ep in eps:
        task = ep.get_non_tensor(keys.INSTRUCTION_KEY)
        writer.add_episode(_episode_frames(ep), task=str(task[0] if isinstance(task, list) else task))
    writer.finalize()
    os.replace(tmp, root)
    log.info("collected %d demos into %s in %.0f s", len(eps), root, time.perf_counter() - t0)
    return root, False


def expert_rates(*, splits: dict, episodes: int, seed: int, kwargs: dict, cache_dir: str | None,
                 expert_noise: float):
    """The scripted expert's ID / OOD report on the evaluation episodes (cached as JSON)."""
    from ttp_rl.envs.evaluate import evaluate_policy
    from ttp_rl.envs.experts.plug_in import PlugInExpert

    task = {k: kwargs["env_kwargs"][k] for k in ("clearance", "start_offset_yz", "start_yaw")}
    tag = _task_tag(**task, expert_noise=expert_noise)
    name = (f"expert-{'-'.join(splits.values())}-seed{seed}-n{episodes}-{tag}"
            f"-T{kwargs['max_episode_steps']}.json")
    path = _cache_root(cache_dir) / name
    if path.exists():
        return json.loads(path.read_text())
    state_kwargs = {**kwargs, "obs_mode": "state", "env_kwargs": task}
    report = evaluate_policy(lambda: PlugInExpert(seed=seed, estimate_noise=expert_noise),
                             splits=splits, episodes=episodes, seed=seed, env_kwargs=state_kwargs)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(report, indent=2))
    os.replace(tmp, path)
    return report


# -- the policy in the env -----------------------------------------------------------------------
def _mask_tactile(td):
    """Tactile-blind input: every hand flagged as having no sensor, history zeroed (in place)."""
    from ttp_rl import keys

    td.set(keys.TACTILE_AVAILABLE_KEY, torch.zeros_like(td.get(keys.TACTILE_AVAILABLE_KEY)))
    td.set(keys.TACTILE_HISTORY_KEY, torch.zeros_like(td.get(keys.TACTILE_HISTORY_KEY)))
    return td


def _env_actor_class():
    from tensordict.nn import TensorDictModuleBase

    from ttp_rl import keys

    class EnvActor(TensorDictModuleBase):
        """A trained TTP policy acting in a ``make_tactile_env`` env.

        Reads the policy's observation keys only (the privileged ``("info", ...)`` entries the
        expert uses never reach it), normalises ``("observation", "state")`` ``[*B, 200]``,
        samples, and writes the denormalised unified chunk ``("vla_action", "chunk")``
        ``[*B, K, 200]`` for :func:`ttp_rl.envs.transforms.chunked_policy` (the ``delta_dims``
        were learnt relative to the current state and get it added back).
        """

        def __init__(self, policy, *, state_normalizer, action_normalizer, tactile: bool,
                     autocast_dtype: torch.dtype | None,
                     delta_dims: torch.Tensor | None = None) -> None:
            super().__init__()
            self.delta_dims = torch.zeros(200, dtype=torch.bool) if delta_dims is None else delta_dims
            self.policy = policy
            self.state_normalizer, self.action_normalizer = state_normalizer, action_normalizer
            self.tactile, self.autocast_dtype = bool(tactile), autocast_dtype
            self._obs_keys = [k for k in policy.in_keys if k != keys.EMBODIMENT_KEY]
            self.in_keys = [*self._obs_keys, keys.EMBODIMENT_KEY]
            self.out_keys = [keys.ACTION_CHUNK_KEY]

        @torch.no_grad()
        def forward(self, tensordict):
            obs = tensordict.select(*self._obs_keys)
            emb = tensordict.get(keys.EMBODIMENT_KEY)  # [*B]
            state = obs.get(keys.STATE_KEY)  # [*B, 200], raw
            obs.set(keys.STATE_KEY, self.state_normalizer.normalize(state, emb))
            if not self.tactile:
                _mask_tactile(obs)
            with torch.autocast("cpu", dtype=self.autocast_dtype,
                                enabled=self.autocast_dtype is not None):
                out = self.policy(obs)
            sample = out.get(keys.ACTION_SAMPLE_KEY).float()  # [*B, K, 200], normalised
            chunk = self.action_normalizer.denormalize(sample, emb)
            tensordict.set(keys.ACTION_CHUNK_KEY, from_delta(chunk, state, self.delta_dims))
            return tensordict

    return EnvActor


def make_env_actor(policy, *, state_normalizer, action_normalizer, tactile: bool = True,
                   chunk: int, replan_interval: int | None, autocast_dtype=None,
                   delta_dims: torch.Tensor | None = None):
    """``policy`` (a TTPPolicy) + normalisers -> an actor writing the env's unified ``"action"``
    ``[*B, 200]`` one step at a time (TorchRL's MultiStepActorWrapper)."""
    from ttp_rl.envs.transforms import chunked_policy

    actor = _env_actor_class()(policy, state_normalizer=state_normalizer,
                               action_normalizer=action_normalizer, tactile=tactile,
                               autocast_dtype=autocast_dtype, delta_dims=delta_dims)
    return chunked_policy(actor, n_steps=chunk, replan_interval=replan_interval)


# -- the run -------------------------------------------------------------------------------------
def _model_config(cfg: DictConfig):
    from ttp_rl.modules import get_config

    m = cfg.model
    return get_config(m.preset, mpg=bool(cfg.tactile), tactile_expert=bool(cfg.tactile),
                      tactile_residual=m.tactile_residual, num_denoise_steps=m.num_denoise_steps,
                      max_text_len=m.max_text_len,
                      time_distribution=m.time_distribution, understanding=m.understanding,
                      vlm_path=m.vlm_path, chunk=cfg.data.chunk, history=cfg.data.history)


#: unified slots whose action chunk is learnt relative to the current state (openpi-style delta
#: actions): the chunk of absolute tcp targets becomes small offsets from the current pose.
DELTA_SLOTS = ("eef_position", "eef_rotation")
#: the action normaliser's scale for dims constant in every demo (the closed gripper): a sample's
#: error there is scaled down by this instead of passing through at scale 1 (logged).
CONSTANT_DIM_SCALE = 1.0e-3


def delta_dims(enabled: bool) -> torch.Tensor:
    """bool ``[200]``: the unified dims of :data:`DELTA_SLOTS` (none when disabled), for
    :func:`ttp_rl.spaces.delta.to_delta` / :func:`~ttp_rl.spaces.delta.from_delta`. Only the
    eef pose is made relative here: the gripper command stays absolute."""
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


def _rate(report: dict, split: str) -> float:
    return float(report["splits"][split]["success_rate"]["mean"])


def _summary(m: dict) -> str:
    rows = [f"{'':<22}{'ID':>10}{'OOD':>10}",
            f"{'TTP (post-trained)':<22}{m['id_success']:10.2f}{m['ood_success']:10.2f}"]
    if m.get("expert_id_success") is not None:
        rows.append(f"{'scripted expert':<22}{m['expert_id_success']:10.2f}"
                    f"{m['expert_ood_success']:10.2f}")
    rows.append(f"episodes per split {m['episodes_per_split']}, init {m['init']['mode']}, "
                f"tactile {m['tactile']}, clearance {m['clearance']:g} m, "
                f"wall time {m['wall_s']:.0f} s")
    return "\n".join(rows)


def run(cfg: DictConfig) -> dict:
    """Post-train and evaluate from a composed config; returns the metrics.json content."""
    t0 = time.perf_counter()
    from ttp_rl import keys
    from ttp_rl.data.samples import TactileChunkDataset, collate_batch
    from ttp_rl.envs.evaluate import evaluate_policy
    from ttp_rl.modules import make_ttp_policy
    from ttp_rl.objectives.flow_matching import FlowMatchingLoss
    from ttp_rl.train.data_order import ResumableBatchOrder
    from ttp_rl.train.distributed import init_distributed
    from ttp_rl.train.trainer import TrainingDiverged, train, warmup_cosine

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    info = init_distributed(device=cfg.device)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    task, d, t, e = cfg.task, cfg.data, cfg.train, cfg.eval

    # 1. initialisation (may run a short pre-training) and demos
    checkpoint, init = resolve_init(cfg)
    t_demo = time.perf_counter()
    root, reused = ensure_demos(env_id=task.env_id, episodes=cfg.demos.episodes,
                                seed=cfg.demos.seed, clearance=task.clearance,
                                camera_size=task.camera_size,
                                max_episode_steps=task.max_episode_steps,
                                start_offset_yz=task.start_offset_yz, start_yaw=task.start_yaw,
                                expert_noise=cfg.demos.expert_noise,
                                cache_dir=cfg.demos.cache_dir)
    demo_s = time.perf_counter() - t_demo

    # 2. data and model
    config = _model_config(cfg)
    if config.image_size != task.camera_size:
        raise SystemExit(f"task.camera_size={task.camera_size!r} must equal the model's "
                         f"image_size={config.image_size!r} (frames are not resized in the env)")
    ds = TactileChunkDataset(root, split="train", chunk=d.chunk, history=d.history,
                             stride=d.stride, val_fraction=d.val_fraction,
                             image_size=(config.image_size, config.image_size), seed=cfg.seed)
    from ttp_rl.data.normalization import fit_state_normalizer

    dims = delta_dims(bool(d.delta_actions))
    norms = {"state": fit_state_normalizer(ds, mode=d.normalization),
             "action": _fit_chunk_normalizer(ds, dims, d.normalization)}

    def prepare(batch):
        ids, state = batch.get(keys.EMBODIMENT_KEY), batch.get(keys.STATE_KEY)
        chunk = to_delta(batch.get(keys.ACTION_CHUNK_KEY), state, dims)
        batch.set(keys.STATE_KEY, norms["state"].normalize(state, ids))
        batch.set(keys.ACTION_CHUNK_KEY, norms["action"].normalize(chunk, ids))
        return batch if cfg.tactile else _mask_tactile(batch)

    ds.normalizer = prepare
    policy = make_ttp_policy(config).to(info.device)
    init["load"] = load_pretrained(policy, checkpoint, config=config) if checkpoint else None
    loss = FlowMatchingLoss(policy.velocity_module, lambda_act=t.lambda_act,
                            lambda_tac=t.lambda_tac, time_distribution=config.time_distribution)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=t.lr, weight_decay=t.weight_decay)
    scheduler = warmup_cosine(optimizer, total_steps=t.steps, warmup_ratio=t.warmup_ratio)

    def batches(start: int):
        order = ResumableBatchOrder(num_samples=len(ds), batch_size=t.batch_size, seed=cfg.seed,
                                    start_batch=start)
        return torch.utils.data.DataLoader(ds, batch_sampler=order, collate_fn=collate_batch,
                                           num_workers=0)

    from torchrl.record.loggers import get_logger

    logger = get_logger(cfg.log.backend, logger_name=str(run_dir), experiment_name="logs")
    extra = {f"normalizer.state.{k}": v for k, v in norms["state"].state_dict().items()}
    extra.update({f"normalizer.action.{k}": v for k, v in norms["action"].state_dict().items()})
    from ttp_rl.train.precision import resolve_precision

    precision = resolve_precision(t.bf16, device=info.device)
    log.info("precision %s: %s", precision.name, precision.reason)
    bf16 = precision.dtype
    try:
        result = train(model=policy, loss_module=loss, optimizer=optimizer, scheduler=scheduler,
                       batches=batches, total_steps=t.steps, dist_info=info,
                       grad_clip=t.grad_clip, autocast_dtype=bf16, run_dir=run_dir,
                       log_every=t.log_every, logger=logger, extra_tensors=lambda: extra,
                       extra_state={"config": OmegaConf.to_container(cfg, resolve=True)})
    except TrainingDiverged as err:
        raise SystemExit(f"training stopped: {err}") from None
    policy.eval()

    # 3. evaluation, ID and OOD, on unseen episodes
    splits = {"id": task.env_id, "ood": task.ood_env_id}
    n = int(e.episodes_per_split)
    kwargs = env_kwargs(clearance=task.clearance, camera_size=task.camera_size,
                        max_episode_steps=task.max_episode_steps, history=d.history,
                        stride=d.stride, rgb=True, start_offset_yz=task.start_offset_yz,
                        start_yaw=task.start_yaw)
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
                               delta_dims=dims,
                               chunk=d.chunk, replan_interval=e.replan_interval,
                               autocast_dtype=bf16),
        splits=splits, episodes=n, seed=e.seed, env_kwargs=kwargs,
        out_path=run_dir / "eval_policy.json", on_batch=on_batch)
    eval_s = time.perf_counter() - t_eval
    expert = (expert_rates(splits=splits, episodes=n, seed=e.seed, kwargs=kwargs,
                           cache_dir=cfg.demos.cache_dir, expert_noise=cfg.demos.expert_noise)
              if e.expert else None)
    metrics = {
        "id_success": _rate(report, "id"), "ood_success": _rate(report, "ood"),
        "expert_id_success": _rate(expert, "id") if expert else None,
        "expert_ood_success": _rate(expert, "ood") if expert else None,
        "episodes_per_split": n, "wall_s": time.perf_counter() - t0,
        "id_interval": report["splits"]["id"]["success_rate"],
        "ood_interval": report["splits"]["ood"]["success_rate"],
        "init": init, "tactile": bool(cfg.tactile), "clearance": float(task.clearance),
        "start_offset_yz": float(task.start_offset_yz), "start_yaw": float(task.start_yaw),
        "expert_noise": float(cfg.demos.expert_noise), "precision": precision.as_dict(),
        "demos": {"path": str(root), "reused": reused, "episodes": len(ds.episodes), "samples": len(ds),
                  "collect_s": demo_s},
        "train": {"steps": result.steps, "wall_s": result.wall_s,
                  "last": result.history[-1] if result.history else None},
        "eval_s": eval_s, "eval_seed": int(e.seed), "replan_interval": e.replan_interval,
        "delta_actions": bool(d.delta_actions),
    }
    tmp = run_dir / "metrics.json.tmp"
    tmp.write_text(json.dumps(metrics, indent=2))
    os.replace(tmp, run_dir / "metrics.json")
    print(_summary(metrics))
    print(f"run directory: {run_dir}")
    return metrics


@hydra.main(config_path="config", config_name="posttrain_plugin", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    run(cfg)


if __name__ == "__main__":
    check_overrides(sys.argv[1:], CONFIG_DIR / "posttrain_plugin.yaml")
    main()
