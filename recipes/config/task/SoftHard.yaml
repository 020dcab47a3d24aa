# @package _global_
# SoftHard-v1 / SoftHardOOD-v1 (ttp_rl/envs/tasks/soft_hard.py): press a look-alike soft or hard
# object with the Inspire hand and push it into the far (soft) or the right (hard) box; OOD:
# cylinders and unseen stiffnesses.
# (a global package: a task may also set the recipe's other keys, e.g. train.steps)
task:
  name: SoftHard
  camera_size: 64
  max_episode_steps: 120 # the expert needs 80-100
  demo_episodes: 24
  eval_episodes: 50      # per split
  env: {}                # the ManiSkill task's keyword arguments (its defaults)
  expert: {}             # the scripted expert's keyword arguments (SoftHardExpert's defaults)
# sized for 20 minutes on a 2-core CPU: 8 minutes of training (about 300 steps on the AMD EPYC
# measured, 1.6 s a step), and the policy re-planned every 12 steps (the cameras render only then)
train:
  time_budget_s: 480
eval:
  replan_interval: 12

