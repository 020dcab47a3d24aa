# @package _global_
# TactilePlugInAxial-v1 / TactilePlugInAxialOOD-v1 (ttp_rl/envs/tasks/plug_in_axial.py): the former
# PlugIn, the plug gripped at its centre and started on the socket's axis (vision suffices there);
# OOD: the socket rendered black.
# (a global package: a task may also set the recipe's other keys, e.g. train.steps)
task:
  name: PlugInAxial
  camera_size: 64        # base camera resolution = the model's image_size (cheap rendering)
  max_episode_steps: 120 # the expert needs ~75 (150 is the task's registered limit)
  demo_episodes: 24
  eval_episodes: 10      # per split (the paper: 10 ID and 5 OOD trials)
  env:                   # the ManiSkill task's keyword arguments
    clearance: 5.0e-4    # the task's default (PlugCharger's 0.5 mm); tight, paper-like: 2.0e-4
    # the plug starts on the socket's axis, 3-6 cm in front of it (the task's default); the harder
    # variant 0.01 / 0.1 (+-1 cm, +-0.1 rad) is not observable to the millimetre from the state or a
    # 64 px camera (ttp_rl/envs/tasks/plug_in.py)
    start_offset_yz: 0.0
    start_yaw: 0.0
  expert:                # the scripted expert's keyword arguments (PlugInAxialExpert)
    estimate_noise: 2.5e-4  # its socket-estimate error per lateral axis (m)
