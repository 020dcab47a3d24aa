# Built-in embodiment 1 (its id: the registration order in ttp_rl/spaces/embodiments.py;
# never change it). Loaded by ttp_rl.spaces.embodiment_file, as a user's own file is.
#
# Franka arm + Inspire hand (Peeling, VaseWiping single hand, PickPlaceChips).
#
# Native layout (19): ``panda_joint1..7`` (0-6, -> ``arm_joint_position``), eef position
# (7-9) and axis-angle rotation (10-12, -> ``eef_position`` / ``eef_rotation``), the Inspire
# hand's 6 DoF (13-18, :data:`INSPIRE_DOF_NAMES`, -> ``dexhand_position``).
format: ttp_rl-embodiment-v1
name: franka_inspire
description: Franka 7-DoF arm + Inspire RH56 hand with piezoresistive touch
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
- field: right_inspire
  slot: dexhand_position
  names: [right_inspire_little, right_inspire_ring, right_inspire_middle, right_inspire_index, right_inspire_thumb_bend,
    right_inspire_thumb_rotate]
tactile:
  sensor: inspire_piezo
  hands: [right]
