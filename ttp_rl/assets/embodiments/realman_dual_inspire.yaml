# Built-in embodiment 2 (its id: the registration order in ttp_rl/spaces/embodiments.py;
# never change it). Loaded by ttp_rl.spaces.embodiment_file, as a user's own file is.
#
# Two Realman arms + two Inspire hands (VaseWiping bimanual, PaperFolding).
#
# The paper's Realman arms are 6-DoF ("two 6-DoF robot arms"), so each arm fills the first 6
# dims of its 7-dim joint slot (a sub-range; dim 56 / 63 stays unused). Native layout (36):
# right arm ``[joints 6, eef position 3, eef axis-angle 3, inspire 6]`` (0-17), then the left
# arm the same (18-35): joints -> ``arm_joint_position`` / ``left_arm_joint_position``, eef ->
# ``eef_*`` / ``left_eef_*``, hands -> ``dexhand_position`` / ``left_dexhand_position``.
format: ttp_rl-embodiment-v1
name: realman_dual_inspire
description: two Realman 6-DoF arms + two Inspire RH56 hands with piezoresistive touch
hands: [left, right]
fields:
- field: right_arm_joints
  slot: arm_joint_position
  names: [right_realman_joint1, right_realman_joint2, right_realman_joint3, right_realman_joint4, right_realman_joint5,
    right_realman_joint6]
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
- field: left_arm_joints
  slot: left_arm_joint_position
  names: [left_realman_joint1, left_realman_joint2, left_realman_joint3, left_realman_joint4, left_realman_joint5,
    left_realman_joint6]
- field: left_eef_position
  slot: left_eef_position
  names: [left_eef_pos_x, left_eef_pos_y, left_eef_pos_z]
- field: left_eef_rotation
  slot: left_eef_rotation
  names: [left_eef_rot_x, left_eef_rot_y, left_eef_rot_z]
- field: left_inspire
  slot: left_dexhand_position
  names: [left_inspire_little, left_inspire_ring, left_inspire_middle, left_inspire_index, left_inspire_thumb_bend,
    left_inspire_thumb_rotate]
tactile:
  sensor: inspire_piezo
  hands: [left, right]
