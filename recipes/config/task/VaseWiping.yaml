# @package _global_
# VaseWiping-v1 / VaseWipingOOD-v1 (ttp_rl/envs/tasks/vase_wiping.py): wipe five marks off the top
# of a vase lying on its side with a sponge held in the Inspire hand, the press inside a 4-10 N
# band the palm array feels; OOD: a tapered vase and a flat whiteboard.
# (a global package: a task may also set the recipe's other keys, e.g. train.steps)
task:
  name: VaseWiping
  camera_size: 64
  max_episode_steps: 120 # the expert needs 55-90
  demo_episodes: 24
  eval_episodes: 50      # per split
  env: {}                # the ManiSkill task's keyword arguments (its defaults)
  expert: {}             # the scripted expert's keyword arguments (VaseWipingExpert's defaults)
# sized for 20 minutes on a 2-core CPU as SoftHard (8 minutes of training, the policy re-planned
# every 12 steps; the cameras render only then)
train:
  time_budget_s: 480
eval:
  replan_interval: 12
