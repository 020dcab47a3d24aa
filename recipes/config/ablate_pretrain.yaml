# The paper's pre-training ablations (recipes/ablate_pretrain.py): every variant at all the data
# and the full model at each data fraction, per seed one recipes/pretrain_bc.py run scored on
# the held-out test split; every cell cached under out_dir, so a killed run resumes.
defaults:
  - _self_

out_dir: outputs/ablate_pretrain
variants: [full, no_tacpred, no_mpg, neither]   # at fraction 1.0 (ttp_rl/suite/ablation.py)
fractions: [0.1, 0.25, 0.5, 1.0]                # data scaling of the full model
seeds: [0, 1, 2]
test_fraction: 0.1     # held out with a fixed seed: the same test episodes for every cell
steps: 600             # training steps of every cell (no time budget: equal for all cells)
validation_batches: 1  # pretrain_bc's own validation (step 0 and the end) steers nothing here
pretrain: []           # pretrain_bc.py overrides for every cell, e.g. "pretrain=['model.preset=small']"
threads: null

ablate:
  quick: false         # true: every cell at a smoke budget (what CI runs)
  report_only: false   # true: the report of the cells finished so far (computes nothing)
  quick_budget:
    steps: 2
    pretrain: [train.batch_size=4, eval.batches=1, eval.batch_size=4, eval.test_batches=1,
               eval.num_samples=1, train.compile=false, train.log_every=1]

hydra:
  run:
    dir: ${out_dir}
  job:
    chdir: false
  output_subdir: null
