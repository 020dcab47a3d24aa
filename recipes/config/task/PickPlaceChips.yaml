# @package _global_
# PickPlaceChips-v1 / PickPlaceChipsOOD-v1 (ttp_rl/envs/tasks/pick_place_chips.py): pinch a
# fragile chip out of its rack with the Inspire hand and lay it on the plate without breaking
# it; OOD: the rack at other places and a flat cracker.
# (a global package: a task may also set the recipe's other keys, e.g. train.steps)
task:
  name: PickPlaceChips
  camera_size: 64
  max_episode_steps: 200 # the expert needs 140-180
  demo_episodes: 24
  eval_episodes: 50      # per split
  env: {}                # the ManiSkill task's keyword arguments (its defaults)
  expert: {}             # the scripted expert's keyword arguments (PickPlaceChipsExpert's)
# sized as SoftHard's for 20 minutes on a 2-core CPU: 8 minutes of training, re-planning every
# 12 steps (the cameras render only then)
train:
  time_budget_s: 480
eval:
  replan_interval: 12
