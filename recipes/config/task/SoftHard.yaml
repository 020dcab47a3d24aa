# SoftHard-v1 / SoftHardOOD-v1 (ttp_rl/envs/tasks/soft_hard.py): press a look-alike soft or hard
# object with the Inspire hand and push it into the far (soft) or the right (hard) box; OOD:
# cylinders and unseen stiffnesses.
name: SoftHard
camera_size: 64
max_episode_steps: 120 # the expert needs 80-100
demo_episodes: 24
eval_episodes: 50      # per split
env: {}                # the ManiSkill task's keyword arguments (its defaults)
expert: {}             # the scripted expert's keyword arguments (SoftHardExpert's defaults)
