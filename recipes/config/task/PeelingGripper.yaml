# @package _global_
# PeelingGripper-v1 / PeelingGripperOOD-v1 (ttp_rl/envs/tasks/peeling_gripper.py): peel a fixed
# capsule vegetable with a peeler held in the gel-pad gripper; a skin patch comes off when the
# blade passes it at 1.5-3.5 N and >= 2 cm/s; above 6 N the blade gouges (fail). The vegetable's
# axis lies +-15 mm off nominal and its radius is 2.0-2.4 cm: only the pads' difference of
# pressure (the blade force pushing the handle into one pad) tells where and how hard the blade
# is. Metric: peeled_cm (summed axial length of the peeled patches). OOD: radius 2.5-2.8 cm,
# 14-16 cm of skin.
task:
  name: PeelingGripper
  camera_size: 64        # base camera resolution = the model's image_size (+-15 mm ~ 1 px)
  max_episode_steps: 300 # the expert's three strokes take 190-300
  demo_episodes: 16
  eval_episodes: 50      # per split
  env: {}                # the ManiSkill task's keyword arguments (its defaults)
  expert: {}             # the scripted expert's keyword arguments (PeelingGripperExpert's)
train:
  steps: 300
  time_budget_s: 540
# the policy re-plans every 12 steps of its 24-step chunk (the cameras render only then): a
# 300-step episode is 25 queries instead of the default interval's 38
eval:
  replan_interval: 12
