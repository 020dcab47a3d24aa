# Post-training of TTP on a registered simulated task (recipes/posttrain.py task=<name>). Paper
# values (Table "Hyperparameters", post-training real-robot column: chunk 24, history 4, stride 4)
# unless a comment says otherwise; the task's own settings are in config/task/<name>.yaml.
defaults:
  - _self_
  - task: PlugIn       # config/task/<name>.yaml, composed after this file: a task may set any key

run_dir: outputs/posttrain/${task.name}/${now:%Y-%m-%d_%H-%M-%S}
seed: 0
deterministic: false   # true: deterministic kernels (slower)
device: cpu            # cpu | cuda | auto (the simulator runs on the CPU either way)
threads: null          # torch intra-op threads (null: torch's default)

init: auto             # auto: newest outputs/pretrain_bc/*/ checkpoint, else a short pre-training
                       # none: the "w/o pre-training" variant; PATH: a pretrain_bc run dir,
                       # its checkpoints/ folder or one checkpoint folder
tactile: true          # false: the tactile-blind variant (no touch input, no tactile expert)

pretrain:              # the short pre-training init=auto runs when no checkpoint exists
  search_dir: outputs/pretrain_bc
  steps: 100
  batch_size: 16

demos:
  episodes: ${task.demo_episodes}
  seed: 0
  cache_dir: null      # null: $TTP_RL_CACHE/demos or ~/.cache/ttp_rl/demos

model:                 # used as is for init=none; with a checkpoint its architecture must match
  preset: tiny
  num_denoise_steps: 10
  max_text_len: 64
  time_distribution: beta
  tactile_residual: true  # touch predicted relative to the last reading (see pretrain_bc.yaml)
  understanding: builtin
  vlm_path: null

data:
  chunk: 24            # K
  history: 4           # L
  stride: 4            # d
  val_fraction: 0.0
  normalization: quantile
  delta_actions: true  # eef position / rotation chunks relative to the current state (openpi)
  # Your own robot: a LeRobot dataset to post-train on instead of the task's scripted demos
  # (checked first; not evaluated: there is no simulator of your robot here). A dataset in
  # native units needs its embodiment (a registered name or an embodiment file, .yaml) and, for
  # touch, hand -> native tactile feature (e.g. {right: observation.tactile.grid}).
  path: null
  embodiment: null
  tactile: {}

train:
  steps: 600
  time_budget_s: null  # seconds for the optimisation alone: fewer steps where train.steps would
                       # overrun it here (one step is timed first; ttp_rl/train/budget.py)
  batch_size: 16
  accumulate: 1        # micro-batches of batch_size per optimisation step (gradient accumulation)
  activation_checkpointing: false  # true: recompute each layer in the backward (memory for compute)
  # the paper's 1e-4 fine-tunes a 2B model; the tiny one, in 600 CPU steps, needs 1e-3 (as in
  # pretrain_bc.yaml): measured action loss 0.41 after 300 steps at 1e-4, 0.07 after 600 at 1e-3
  lr: 1.0e-3
  weight_decay: 1.0e-5
  warmup_ratio: 0.05
  grad_clip: 1.0
  bf16: auto           # auto | true | false, as in pretrain_bc.yaml (ttp_rl/train/precision.py)
  lambda_act: 1.0
  lambda_tac: 1.0
  tactile_weighting: velocity  # velocity (the paper's loss) | clean (FlowMatchingLoss)
  log_every: 25
  check_finite_every_step: false  # true: read the loss back every step (a host sync; debug)

eval:
  episodes_per_split: ${task.eval_episodes}
  seed: 1000             # differs from demos.seed: evaluation episodes are unseen
  replan_interval: 8     # re-query the policy every 8 steps of a 24-step chunk
  max_episode_steps: null  # the evaluation's episode length (null: the task's; the demos always
                           # run the task's, so that the expert can finish them)
  expert: true           # also evaluate the scripted expert on the same episodes (cached)

log:
  backend: csv
  rerun: false         # true: log every evaluation rollout batch to <run_dir>/rerun/eval_<split>_<i>.rrd

hydra:
  run:
    dir: ${run_dir}
  job:
    chdir: false
