# The benchmark suite (recipes/suite.py): every task x policy x training seed post-trained
# (recipes/posttrain.py with the task's config/task/<name>.yaml) and evaluated ID and OOD on the
# same seeded test episodes; every cell cached under out_dir, so a killed suite resumes.
defaults:
  - _self_

out_dir: outputs/suite
tasks: all             # all: every task with a config under config/task/; or a list, [PlugIn, Peeling]
policies: [expert, expert_blind, ttp, ttp_scratch, blind]
                       # expert / expert_blind: the scripted expert, with its touch and zeroed;
                       # ttp: post-trained from init; ttp_scratch: init=none ("w/o pre-training");
                       # blind: the tactile-blind variant (tactile=false) from init
seeds: [0]             # training seeds of the trained policies
episodes: 50           # test episodes per split
eval_seed: 1000        # the test episodes' seed (posttrain.yaml's eval.seed: unseen by the demos)
init: auto             # the pre-training checkpoint of ttp and blind (auto: the newest under
                       # outputs/pretrain_bc/, else a short pre-training), resolved once at the
                       # start and recorded: every cell starts from the same one
posttrain: [train.steps=300, train.time_budget_s=null]
                       # posttrain.py overrides for every trained cell: by default exactly 300
                       # steps (no time budget: a cell trains the same whatever the machine's load)
threads: null          # torch intra-op threads

suite:
  quick: false         # true: every task at a smoke budget (what CI runs), into out_dir
  report_only: false   # true: the report of the cells finished so far (computes nothing)
  quick_budget:        # what quick=true changes
    episodes: 1
    max_episode_steps: 24    # the evaluation's (eval.max_episode_steps); demos run the task's
    posttrain: [demos.episodes=1, train.steps=2, train.time_budget_s=null, train.batch_size=4,
                pretrain.steps=2, pretrain.batch_size=4, eval.replan_interval=12]

hydra:
  run:
    dir: ${out_dir}
  job:
    chdir: false
  output_subdir: null
