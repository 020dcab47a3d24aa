# Built-in embodiment 0 (its id: the registration order in ttp_rl/spaces/embodiments.py;
# never change it). Loaded by ttp_rl.spaces.embodiment_file, as a user's own file is.
#
# Bimanual human hands (MANO); the pre-training data (HOI-Tac / DeskTask-Tac).
#
# Native layout (122): right hand ``[transl 3, global_orient 3, beta 10, theta 45]``
# (0-60), then the left hand the same (61-121). ``transl`` is the wrist translation
# (-> ``eef_position`` / ``left_eef_position``), ``global_orient`` the wrist axis-angle
# (-> ``eef_rotation`` / ``left_eef_rotation``), ``beta`` the shape (-> ``right_beta`` /
# ``left_beta``, state only), ``theta`` the 15 joints' axis-angles in MANO joint order
# (:data:`MANO_JOINT_NAMES`, -> ``right_theta`` / ``left_theta``). Touch: the glove, already on
# the MANO surface.
format: ttp_rl-embodiment-v1
name: human_mano
description: bimanual human hands, MANO parameters + wrist pose, tactile glove
hands: [left, right]
fields:
- field: right_transl
  slot: eef_position
  names: [right_transl_x, right_transl_y, right_transl_z]
- field: right_global_orient
  slot: eef_rotation
  names: [right_global_orient_x, right_global_orient_y, right_global_orient_z]
- field: right_beta
  slot: right_beta
  names: [right_beta_0, right_beta_1, right_beta_2, right_beta_3, right_beta_4, right_beta_5, right_beta_6,
    right_beta_7, right_beta_8, right_beta_9]
- field: right_theta
  slot: right_theta
  names: [right_index1_rx, right_index1_ry, right_index1_rz, right_index2_rx, right_index2_ry, right_index2_rz,
    right_index3_rx, right_index3_ry, right_index3_rz, right_middle1_rx, right_middle1_ry, right_middle1_rz,
    right_middle2_rx, right_middle2_ry, right_middle2_rz, right_middle3_rx, right_middle3_ry, right_middle3_rz,
    right_pinky1_rx, right_pinky1_ry, right_pinky1_rz, right_pinky2_rx, right_pinky2_ry, right_pinky2_rz,
    right_pinky3_rx, right_pinky3_ry, right_pinky3_rz, right_ring1_rx, right_ring1_ry, right_ring1_rz,
    right_ring2_rx, right_ring2_ry, right_ring2_rz, right_ring3_rx, right_ring3_ry, right_ring3_rz, right_thumb1_rx,
    right_thumb1_ry, right_thumb1_rz, right_thumb2_rx, right_thumb2_ry, right_thumb2_rz, right_thumb3_rx,
    right_thumb3_ry, right_thumb3_rz]
- field: left_transl
  slot: left_eef_position
  names: [left_transl_x, left_transl_y, left_transl_z]
- field: left_global_orient
  slot: left_eef_rotation
  names: [left_global_orient_x, left_global_orient_y, left_global_orient_z]
- field: left_beta
  slot: left_beta
  names: [left_beta_0, left_beta_1, left_beta_2, left_beta_3, left_beta_4, left_beta_5, left_beta_6, left_beta_7,
    left_beta_8, left_beta_9]
- field: left_theta
  slot: left_theta
  names: [left_index1_rx, left_index1_ry, left_index1_rz, left_index2_rx, left_index2_ry, left_index2_rz,
    left_index3_rx, left_index3_ry, left_index3_rz, left_middle1_rx, left_middle1_ry, left_middle1_rz,
    left_middle2_rx, left_middle2_ry, left_middle2_rz, left_middle3_rx, left_middle3_ry, left_middle3_rz,
    left_pinky1_rx, left_pinky1_ry, left_pinky1_rz, left_pinky2_rx, left_pinky2_ry, left_pinky2_rz, left_pinky3_rx,
    left_pinky3_ry, left_pinky3_rz, left_ring1_rx, left_ring1_ry, left_ring1_rz, left_ring2_rx, left_ring2_ry,
    left_ring2_rz, left_ring3_rx, left_ring3_ry, left_ring3_rz, left_thumb1_rx, left_thumb1_ry, left_thumb1_rz,
    left_thumb2_rx, left_thumb2_ry, left_thumb2_rz, left_thumb3_rx, left_thumb3_ry, left_thumb3_rz]
tactile:
  sensor: mano_surface
  hands: [left, right]
