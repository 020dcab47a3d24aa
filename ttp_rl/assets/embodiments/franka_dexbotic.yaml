# Built-in embodiment 4 (its id: the registration order in ttp_rl/spaces/embodiments.py;
# never change it). Loaded by ttp_rl.spaces.embodiment_file, as a user's own file is.
#
# Franka arm + 12-DoF DexBotic hand with 3-axis fingertip sensors (PlugIn DexBotic).
#
# Native layout (25): ``panda_joint1..7`` (0-6), eef position (7-9), eef axis-angle (10-12),
# hand joints 1-6 (13-18, -> ``dexhand_position`` 20-25) and hand joints 7-12 (19-24, -> the
# paper's unnamed "Right hand extension" 26-31: the documented exception, a field on
# ``dexhand_position`` with ``offset=6``). Joint names are ``dexbotic_joint1..12`` (no public
# joint naming was available).
format: ttp_rl-embodiment-v1
name: franka_dexbotic
description: Franka 7-DoF arm + 12-DoF DexBotic hand with 3-axis fingertip touch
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
- field: dexbotic_main
  slot: dexhand_position
  names: [dexbotic_joint1, dexbotic_joint2, dexbotic_joint3, dexbotic_joint4, dexbotic_joint5, dexbotic_joint6]
- field: dexbotic_extension
  slot: dexhand_position
  names: [dexbotic_joint7, dexbotic_joint8, dexbotic_joint9, dexbotic_joint10, dexbotic_joint11, dexbotic_joint12]
  offset: 6
tactile:
  sensor: fingertip_3axis
  hands: [right]
