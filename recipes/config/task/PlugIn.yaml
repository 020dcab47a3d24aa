# @package _global_
# TactilePlugIn-v1 / TactilePlugInOOD-v1 (ttp_rl/envs/tasks/plug_in.py): insert a held plug into a
# socket whose mouth the camera cannot see, the plug held at a random height in the hand (+-4 mm,
# 8x the slots' clearance) that only the gel pads' imprint shows; OOD: the socket rendered black.
# (a global package: a task may also set the recipe's other keys, e.g. train.steps)
task:
  name: PlugIn
  camera_size: 64        # base camera resolution = the model's image_size (4 mm is sub-pixel)
  max_episode_steps: 60  # the expert needs 20-35
  demo_episodes: 24
  eval_episodes: 50      # per split
  env: {}                # the ManiSkill task's keyword arguments (its defaults)
  expert: {}             # the scripted expert's keyword arguments (PlugInExpert's defaults)
# sized for 20 minutes on a 2-core CPU: 300 steps (7.5 minutes on the AMD EPYC measured, 1.5 s a
# step), at most 9 minutes of optimisation where a step is slower (train.time_budget_s sizes the
# steps to a timed one), the rest demos, the policy's and the expert's 50 + 50 episodes
train:
  steps: 300
  time_budget_s: 540
