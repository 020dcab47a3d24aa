# Built-in embodiment 3 (its id: the registration order in ttp_rl/spaces/embodiments.py;
# never change it). Loaded by ttp_rl.spaces.embodiment_file, as a user's own file is.
#
# Franka arm + DM-Tac visuo-tactile parallel gripper (Peeling / PlugIn with the gripper).
#
# Native layout (14): ``panda_joint1..7`` (0-6), eef position (7-9), eef axis-angle (10-12),
# gripper opening (13, -> ``gripper_position``, 0 closed .. 1 open, the slot table's convention).
format: ttp_rl-embodiment-v1
name: franka_gripper
description: Franka 7-DoF arm + parallel gripper with DM-Tac visuo-tactile pads
hands: [right]
fields:
- field: right_arm_joints
  slot: arm_joint_position
  names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
- field: right_eef_position
  slot: eef_position
  names: [right_eef_pos_x, right_eef_pos_y, right_eef_pos_z]
- field: right_eef_rotation
  slot: eef_rotation
  names: [right_eef_rot_x, right_eef_rot_y, right_eef_rot_z]
- field: gripper
  slot: gripper_position
  names: [gripper_opening]
tactile:
  sensor: gripper_gel_pad
  hands: [right]
