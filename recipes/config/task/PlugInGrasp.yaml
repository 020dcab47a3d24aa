# @package _global_
# TactilePlugInGrasp-v1 / TactilePlugInGraspOOD-v1 (ttp_rl/envs/tasks/plug_in.py): PlugIn with the
# plug held at a random height in the hand (+-4 mm, 8x the slots' clearance) that only the gel
# pads' imprint shows; OOD: the socket rendered black.
# (a global package: a task may also set the recipe's other keys, e.g. train.steps)
task:
  name: PlugInGrasp
  camera_size: 64        # base camera resolution = the model's image_size (4 mm is sub-pixel)
  max_episode_steps: 100 # the expert needs 20-35
  demo_episodes: 24
  eval_episodes: 50      # per split
  env: {}                # the ManiSkill task's keyword arguments (its defaults)
  expert: {}             # the scripted expert's keyword arguments (PlugInGraspExpert's defaults)
# sized for 20 minutes on a 2-core CPU: 9 minutes of optimisation (train.time_budget_s sizes the
# steps to a timed one), the rest demos, the policy's and the expert's 50 + 50 episodes
train:
  time_budget_s: 540
