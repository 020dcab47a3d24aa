# Tactile pre-training (recipes/pretrain_bc.py). Paper values (Table "Hyperparameters",
# pre-training column) unless a comment says otherwise; sizes fit a 2-core CPU by default.
run_dir: outputs/pretrain_bc/${now:%Y-%m-%d_%H-%M-%S}
seed: 0
resume: false          # continue run_dir's latest checkpoint
deterministic: true    # deterministic kernels: a resumed run reproduces an uninterrupted one
device: auto           # auto | cpu | cuda
threads: null          # torch intra-op threads (null: torch's default)

model:
  preset: tiny         # tiny | small | paper (ttp_rl.modules.TTPConfig presets)
  width: null          # override the preset's understanding width (null: the preset's)
  expert_width: null   # override the experts' width
  depth: null          # override the number of layers
  patch_size: null     # override the image patch size (null: the preset's)
  mpg: true            # false: the paper's "w/o MPG" ablation
  tactile_expert: true # false: the paper's "w/o tac-pred" ablation
  # true: the tactile flow predicts the change from the last reading (like delta_actions for the
  # action chunk; ttp_rl/objectives/flow_matching.py); false: the paper's absolute readings
  tactile_residual: true
  num_denoise_steps: 10
  max_text_len: 64     # byte-level instruction tokens (the default dataset's longest is ~55)
  time_distribution: beta  # beta (Being-H0.5's schedule) | uniform
  understanding: builtin   # builtin | internvl
  vlm_path: null           # local InternVL-3.5 checkpoint when understanding=internvl

data:
  path: null           # a LeRobot-format dataset folder; null: the embedded corpus of data.mix
  # the embedded corpus (ttp_rl/data/corpus.py): episodes per part, generated once into cache_dir:
  # human (the synthetic H-Tac-like data, both hands) and sim (scripted ManiSkill robot episodes,
  # their contact patches projected onto MANO as InternData-Tac's); {human: 200, sim: 0}: the
  # human part alone
  mix: {human: 200, sim: 24}
  cache_dir: null      # where the corpus is generated (null: $TTP_RL_CACHE or ~/.cache/ttp_rl)
  # a data.path in a robot's native units (LeRobot's own datasets): its embodiment (a registered
  # name or an embodiment file, .yaml) and hand -> native tactile feature; mapped on the fly
  embodiment: null
  tactile: {}
  chunk: 32            # K
  history: 4           # L
  stride: 8            # d
  fraction: 1.0        # data-scaling ablation: 0.1 | 0.25 | 0.5 | 0.75 | 1.0 of the train episodes
  val_fraction: 0.1
  # that share of the episodes held out (the same for every seed: ttp_rl.data.samples.
  # TEST_SPLIT_SEED) and scored once at the end (metrics.json "test", what the README reports);
  # validation ("initial" / "final") is for tuning. 0: no test split (the splits of before)
  test_fraction: 0.1
  num_workers: 0       # DataLoader workers (0 is fastest on 2 cores: see benchmarks/bench_data.py)
  normalization: quantile  # quantile (q01/q99 -> [-1, 1]) | mean_std | min_max
  delta_actions: true  # chunks relative to the current state (openpi's DeltaActions); see ttp_rl/spaces/delta.py

hand:
  mano_dir: null       # folder with MANO_RIGHT.pkl / MANO_LEFT.pkl; null: the stand-in hand

train:
  steps: 600           # at most; fewer where they would overrun time_budget_s on this machine
  # Wall-clock budget of the whole run (s, from the process start): a short probe times one
  # training step and one validation sample, and a machine too slow for `steps` takes fewer (a
  # multiple of 50), and validates on fewer of eval.batches where validation would take over a
  # quarter of the budget; logged with the measured figures and written to metrics.json
  # ("budget"). A resumed run keeps its steps. null: always `steps` and eval.batches.
  time_budget_s: 570
  batch_size: 16
  accumulate: 1        # micro-batches of batch_size per optimisation step (gradient accumulation)
  activation_checkpointing: false  # true: recompute each layer in the backward (memory for compute)
  # The paper's 1e-4 is for fine-tuning a pre-initialised 2B VLM for 150k steps; the tiny model,
  # trained from scratch in a few hundred CPU steps, learns far too slowly with it (measured at
  # step 100: MPJPE 180 mm vs 120 mm, tactile error 0.30 vs 0.15). train.lr=1e-4 is the paper's.
  lr: 1.0e-3
  weight_decay: 1.0e-5
  warmup_ratio: 0.05
  grad_clip: 1.0
  # auto: bf16 autocast where the hardware does bf16 natively (AMX / AVX512-BF16, a bf16 GPU),
  # fp32 elsewhere (emulated bf16 is ~40x slower on AVX2-only CPUs); true | false force it
  # (ttp_rl/train/precision.py). The choice and its reason go to the log and metrics.json.
  bf16: auto
  compile: true        # torch.compile the model's training forward (~1.3x here; ~75 s to compile cold)
  lambda_act: 1.0
  lambda_tac: 1.0
  tactile_weighting: velocity  # velocity (the paper's loss) | clean (FlowMatchingLoss)
  log_every: 10
  check_finite_every_step: false  # true: read the loss back every step (a host sync; debug)
  eval_every: 0        # 0: validate at step 0 and at the end only (each ~20 s with eval.num_samples=5)
  checkpoint_every: 100
  find_unused_parameters: true  # DDP: MPG's anchor projections get no gradient (stop-grad on g),
                               # nor does the last query block's MLP (the answer reads only its K/V)

eval:
  batches: 4
  batch_size: 32
  # samples per validation sample; every metric scores their element-wise median, the point
  # forecast for absolute error (ttp_rl/eval/pretrain.py says why one sample is not scored)
  num_samples: 5
  seed: 1234
  test_batches: 8      # batches of the test split scored at the end (null: all of them)

log:
  backend: csv         # csv | tensorboard
  rerun: false         # true: log validation predictions to <run_dir>/rerun/val.rrd (Rerun)

hydra:
  run:
    dir: ${run_dir}
  job:
    chdir: false
