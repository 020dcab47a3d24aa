# Built-in embodiment 5 (its id: the registration order in ttp_rl/spaces/embodiments.py;
# never change it). Loaded by ttp_rl.spaces.embodiment_file, as a user's own file is.
#
# LIBERO's Panda: its 8-dim state, no touch.
#
# Native layout (8): eef position (0-2, ``robot0_eef_pos``, -> ``eef_position``), eef
# axis-angle (3-5, from ``robot0_eef_quat``, -> ``eef_rotation``), the 2 finger joints
# (6-7, ``robot0_gripper_qpos``, -> ``libero_gripper_position``).
format: ttp_rl-embodiment-v1
name: libero
description: LIBERO benchmark Panda (eef pose + gripper qpos), no tactile sensor
hands: [right]
fields:
- field: eef_position
  slot: eef_position
  names: [eef_pos_x, eef_pos_y, eef_pos_z]
- field: eef_rotation
  slot: eef_rotation
  names: [eef_axis_angle_x, eef_axis_angle_y, eef_axis_angle_z]
- field: gripper_qpos
  slot: libero_gripper_position
  names: [gripper_qpos_0, gripper_qpos_1]
