# Post-training of TTP on TactilePlugIn-v1 (recipes/posttrain_plugin.py). Paper values (Table
# "Hyperparameters", post-training real-robot column: chunk 24, history 4, stride 4) unless a
# comment says otherwise; sizes fit the 15-minute budget of a 2-core CPU by default.
run_dir: outputs/posttrain_plugin/${now:%Y-%m-%d_%H-%M-%S}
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

task:
  env_id: TactilePlugIn-v1
  ood_env_id: TactilePlugInOOD-v1  # the socket rendered black
  clearance: 5.0e-4    # the task's default (PlugCharger's 0.5 mm); tight, paper-like: 2.0e-4
  # the plug starts on the socket's axis, 3-6 cm in front of it (the task's default); the harder
  # variant 0.01 / 0.1 (+-1 cm, +-0.1 rad) is not observable to the millimetre from the state or a
  # 64 px camera (ttp_rl/envs/tasks/plug_in.py)
  start_offset_yz: 0.0
  start_yaw: 0.0
  camera_size: 64      # base camera resolution = the model's image_size (cheap rendering)
  max_episode_steps: 120  # the expert needs ~75 (150 is the task's registered limit)

demos:
  episodes: 24
  seed: 0
  expert_noise: 2.5e-4 # the expert's socket-estimate error per lateral axis (m; PlugInExpert)
  cache_dir: null      # null: $TTP_RL_CACHE/plugin_demos or ~/.cache/ttp_rl/plugin_demos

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

train:
  steps: 600
  batch_size: 16
  # the paper's 1e-4 fine-tunes a 2B model; the tiny one, in 600 CPU steps, needs 1e-3 (as in
  # pretrain_bc.yaml): measured action loss 0.41 after 300 steps at 1e-4, 0.07 after 600 at 1e-3
  lr: 1.0e-3
  weight_decay: 1.0e-5
  warmup_ratio: 0.05
  grad_clip: 1.0
  bf16: auto           # auto | true | false, as in pretrain_bc.yaml (ttp_rl/train/precision.py)
  lambda_act: 1.0
  lambda_tac: 1.0
  log_every: 25

eval:
  episodes_per_split: 10  # the paper: 10 ID and 5 OOD trials
  seed: 1000             # differs from demos.seed: evaluation episodes are unseen
  replan_interval: 8     # re-query the policy every 8 steps of a 24-step chunk
  expert: true           # also evaluate the scripted expert on the same episodes (cached)

log:
  backend: csv
  rerun: false         # true: log every evaluation rollout batch to <run_dir>/rerun/eval_<split>_<i>.rrd

hydra:
  run:
    dir: ${run_dir}
  job:
    chdir: false
