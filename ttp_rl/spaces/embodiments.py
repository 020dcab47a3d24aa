"""The embodiment registry and the paper's platforms.

Built-in embodiments (paper Sec. "Real-robot experiments" and the LIBERO benchmark); their ids
(the ``embodiment_id`` key of :mod:`ttp_rl.keys`) are their registration order, which is fixed:

== ======================== ===== ====================================================
id name                     dims  platform
== ======================== ===== ====================================================
0  ``human_mano``           122   bimanual human hands (MANO), tactile glove
1  ``franka_inspire``       19    Franka arm + Inspire hand (piezoresistive)
2  ``realman_dual_inspire`` 36    two Realman arms + two Inspire hands
3  ``franka_gripper``       14    Franka arm + DM-Tac visuo-tactile gripper
4  ``franka_dexbotic``      25    Franka arm + 12-DoF DexBotic hand (3-axis fingertips)
5  ``libero``               8     LIBERO's Panda (eef pose + 2 finger joints), no touch
== ======================== ===== ====================================================

:func:`register_embodiment` appends more (e.g. a simulated robot) with the next ids; never
reorder the built-ins: ids are stored in datasets and checkpoints. Each platform's native layout
is in its builder's docstring (a single arm is the right arm: slots ``eef_*``,
``arm_joint_position``, ``dexhand_position``, ``gripper_position``). Rotations are axis-angle
(the slot table's convention).

Examples:
    >>> import torch
    >>> emb = get_embodiment("franka_gripper")
    >>> u = emb.to_unified(torch.randn(4, emb.native_dim))  # [4, 200]
    >>> emb.from_unified(u).shape, embodiment_id("franka_gripper"), embodiment_name(3)
    (torch.Size([4, 14]), 3, 'franka_gripper')
"""

from __future__ import annotations

import torch

from ttp_rl.spaces.adapter import Embodiment, FieldMap

__all__ = [
    "EMBODIMENTS",
    "register_embodiment",
    "get_embodiment",
    "embodiment_id",
    "embodiment_name",
    "mask_table",
    "MANO_JOINT_NAMES",
    "INSPIRE_DOF_NAMES",
]

#: name -> embodiment, in registration order (the order defines :func:`embodiment_id`).
EMBODIMENTS: dict[str, Embodiment] = {}


def register_embodiment(embodiment: Embodiment) -> Embodiment:
    """Add ``embodiment`` to :data:`EMBODIMENTS` (next id); a duplicate name raises ``ValueError``."""
    if not isinstance(embodiment, Embodiment):
        raise TypeError(
            f"register_embodiment expects an Embodiment, got {type(embodiment).__name__}"
        )
    if embodiment.name in EMBODIMENTS:
        raise ValueError(
            f"embodiment {embodiment.name!r} is already registered "
            f"(id {embodiment_id(embodiment.name)}); pick another name"
        )
    EMBODIMENTS[embodiment.name] = embodiment
    return embodiment


def get_embodiment(name: str) -> Embodiment:
    """The registered embodiment ``name``; unknown names raise ``KeyError`` listing the known ones."""
    try:
        return EMBODIMENTS[name]
    except KeyError:
        raise KeyError(
            f"unknown embodiment {name!r}; known embodiments: {', '.join(EMBODIMENTS)}"
        ) from None


def embodiment_id(name: str) -> int:
    """Stable integer id of ``name`` (its registration order)."""
    get_embodiment(name)
    return list(EMBODIMENTS).index(name)


def embodiment_name(id: int) -> str:
    """Inverse of :func:`embodiment_id`; an unknown id raises ``KeyError`` listing the known ones."""
    names = list(EMBODIMENTS)
    if isinstance(id, bool) or not isinstance(id, int) or not 0 <= id < len(names):
        known = ", ".join(f"{i}={n}" for i, n in enumerate(names))
        raise KeyError(f"unknown embodiment id {id!r}; known ids: {known}")
    return names[id]


def mask_table(kind: str = "state", device: torch.device | str | None = None) -> torch.Tensor:
    """bool ``[num_embodiments, 200]``: row ``i`` is embodiment ``i``'s state or action mask.

    Index it with an ``embodiment_id [*B]`` tensor to get ``[*B, 200]`` masks without host syncs.
    """
    if kind not in ("state", "action"):
        raise ValueError(f"mask kind must be 'state' or 'action', got {kind!r}")
    rows = [
        e.state_mask(device) if kind == "state" else e.action_mask(device)
        for e in EMBODIMENTS.values()
    ]
    return torch.stack(rows)  # [E, 200]


# -- building blocks ---------------------------------------------------------------------------
#: MANO's 15 articulated joints, in MANO's own order (theta = 15 x 3 axis-angle).
MANO_JOINT_NAMES: tuple[str, ...] = tuple(
    f"{finger}{k}" for finger in ("index", "middle", "pinky", "ring", "thumb") for k in (1, 2, 3)
)
#: The Inspire RH56 hand's 6 actuated DoF, in its controller's order.
INSPIRE_DOF_NAMES: tuple[str, ...] = (
    "little",
    "ring",
    "middle",
    "index",
    "thumb_bend",
    "thumb_rotate",
)


def _xyz(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}_{a}" for a in "xyz")


def _eef(side: str) -> tuple[FieldMap, FieldMap]:
    """End-effector pose of the ``side`` arm: position (3) and axis-angle rotation (3)."""
    pre = "" if side == "right" else "left_"
    return (
        FieldMap(f"{side}_eef_position", f"{pre}eef_position", _xyz(f"{side}_eef_pos")),
        FieldMap(f"{side}_eef_rotation", f"{pre}eef_rotation", _xyz(f"{side}_eef_rot")),
    )


def _arm(side: str, joint_names: tuple[str, ...]) -> FieldMap:
    slot_name = "arm_joint_position" if side == "right" else "left_arm_joint_position"
    return FieldMap(f"{side}_arm_joints", slot_name, joint_names)


def _inspire(side: str) -> FieldMap:
    slot_name = "dexhand_position" if side == "right" else "left_dexhand_position"
    return FieldMap(
        f"{side}_inspire", slot_name, tuple(f"{side}_inspire_{n}" for n in INSPIRE_DOF_NAMES)
    )


PANDA_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))


def human_mano() -> Embodiment:
    """Bimanual human hands (MANO); the pre-training data (HOI-Tac / DeskTask-Tac).

    Native layout (122): right hand ``[transl 3, global_orient 3, beta 10, theta 45]``
    (0-60), then the left hand the same (61-121). ``transl`` is the wrist translation
    (-> ``eef_position`` / ``left_eef_position``), ``global_orient`` the wrist axis-angle
    (-> ``eef_rotation`` / ``left_eef_rotation``), ``beta`` the shape (-> ``right_beta`` /
    ``left_beta``, state only), ``theta`` the 15 joints' axis-angles in MANO joint order
    (:data:`MANO_JOINT_NAMES`, -> ``right_theta`` / ``left_theta``). Touch: the glove, already on
    the MANO surface.
    """
    fields: list[FieldMap] = []
    for side in ("right", "left"):
        pre = "" if side == "right" else "left_"
        fields += [
            FieldMap(f"{side}_transl", f"{pre}eef_position", _xyz(f"{side}_transl")),
            FieldMap(f"{side}_global_orient", f"{pre}eef_rotation", _xyz(f"{side}_global_orient")),
            FieldMap(f"{side}_beta", f"{side}_beta", tuple(f"{side}_beta_{i}" for i in range(10))),
            FieldMap(
                f"{side}_theta",
                f"{side}_theta",
                tuple(f"{side}_{j}_{a}" for j in MANO_JOINT_NAMES for a in ("rx", "ry", "rz")),
            ),
        ]
    return Embodiment(
        name="human_mano",
        native_dim=122,
        fields=tuple(fields),
        hands=("left", "right"),
        tactile_hands=("left", "right"),
        tactile_sensor="mano_surface",
        description="bimanual human hands, MANO parameters + wrist pose, tactile glove",
    )


def franka_inspire() -> Embodiment:
    """Franka arm + Inspire hand (Peeling, VaseWiping single hand, PickPlaceChips).

    Native layout (19): ``panda_joint1..7`` (0-6, -> ``arm_joint_position``), eef position
    (7-9) and axis-angle rotation (10-12, -> ``eef_position`` / ``eef_rotation``), the Inspire
    hand's 6 DoF (13-18, :data:`INSPIRE_DOF_NAMES`, -> ``dexhand_position``).
    """
    return Embodiment(
        name="franka_inspire",
        native_dim=19,
        fields=(_arm("right", PANDA_JOINTS), *_eef("right"), _inspire("right")),
        hands=("right",),
        tactile_hands=("right",),
        tactile_sensor="inspire_piezo",
        description="Franka 7-DoF arm + Inspire RH56 hand with piezoresistive touch",
    )


def realman_dual_inspire() -> Embodiment:
    """Two Realman arms + two Inspire hands (VaseWiping bimanual, PaperFolding).

    The paper's Realman arms are 6-DoF ("two 6-DoF robot arms"), so each arm fills the first 6
    dims of its 7-dim joint slot (a sub-range; dim 56 / 63 stays unused). Native layout (36):
    right arm ``[joints 6, eef position 3, eef axis-angle 3, inspire 6]`` (0-17), then the left
    arm the same (18-35): joints -> ``arm_joint_position`` / ``left_arm_joint_position``, eef ->
    ``eef_*`` / ``left_eef_*``, hands -> ``dexhand_position`` / ``left_dexhand_position``.
    """
    fields: list[FieldMap] = []
    for side in ("right", "left"):
        joints = tuple(f"{side}_realman_joint{i}" for i in range(1, 7))
        fields += [_arm(side, joints), *_eef(side), _inspire(side)]
    return Embodiment(
        name="realman_dual_inspire",
        native_dim=36,
        fields=tuple(fields),
        hands=("left", "right"),
        tactile_hands=("left", "right"),
        tactile_sensor="inspire_piezo",
        description="two Realman 6-DoF arms + two Inspire RH56 hands with piezoresistive touch",
    )


def franka_gripper() -> Embodiment:
    """Franka arm + DM-Tac visuo-tactile parallel gripper (Peeling / PlugIn with the gripper).

    Native layout (14): ``panda_joint1..7`` (0-6), eef position (7-9), eef axis-angle (10-12),
    gripper opening (13, -> ``gripper_position``, 0 closed .. 1 open, the slot table's convention).
    """
    grip = FieldMap("gripper", "gripper_position", ("gripper_opening",))
    return Embodiment(
        name="franka_gripper",
        native_dim=14,
        fields=(_arm("right", PANDA_JOINTS), *_eef("right"), grip),
        hands=("right",),
        tactile_hands=("right",),
        tactile_sensor="gripper_gel_pad",
        description="Franka 7-DoF arm + parallel gripper with DM-Tac visuo-tactile pads",
    )


def franka_dexbotic() -> Embodiment:
    """Franka arm + 12-DoF DexBotic hand with 3-axis fingertip sensors (PlugIn DexBotic).

    Native layout (25): ``panda_joint1..7`` (0-6), eef position (7-9), eef axis-angle (10-12),
    hand joints 1-6 (13-18, -> ``dexhand_position`` 20-25) and hand joints 7-12 (19-24, -> the
    paper's unnamed "Right hand extension" 26-31: the documented exception, a field on
    ``dexhand_position`` with ``offset=6``). Joint names are ``dexbotic_joint1..12`` (no public
    joint naming was available).
    """
    names = tuple(f"dexbotic_joint{i}" for i in range(1, 13))
    hand = (
        FieldMap("dexbotic_main", "dexhand_position", names[:6]),
        FieldMap("dexbotic_extension", "dexhand_position", names[6:], offset=6),
    )
    return Embodiment(
        name="franka_dexbotic",
        native_dim=25,
        fields=(_arm("right", PANDA_JOINTS), *_eef("right"), *hand),
        hands=("right",),
        tactile_hands=("right",),
        tactile_sensor="fingertip_3axis",
        description="Franka 7-DoF arm + 12-DoF DexBotic hand with 3-axis fingertip touch",
    )


def libero() -> Embodiment:
    """LIBERO's Panda: its 8-dim state, no touch.

    Native layout (8): eef position (0-2, ``robot0_eef_pos``, -> ``eef_position``), eef
    axis-angle (3-5, from ``robot0_eef_quat``, -> ``eef_rotation``), the 2 finger joints
    (6-7, ``robot0_gripper_qpos``, -> ``libero_gripper_position``).
    """
    return Embodiment(
        name="libero",
        native_dim=8,
        fields=(
            FieldMap("eef_position", "eef_position", _xyz("eef_pos")),
            FieldMap("eef_rotation", "eef_rotation", _xyz("eef_axis_angle")),
            FieldMap(
                "gripper_qpos", "libero_gripper_position", ("gripper_qpos_0", "gripper_qpos_1")
            ),
        ),
        hands=("right",),
        tactile_hands=(),
        tactile_sensor="none",
        description="LIBERO benchmark Panda (eef pose + gripper qpos), no tactile sensor",
    )


for _build in (
    human_mano,
    franka_inspire,
    realman_dual_inspire,
    franka_gripper,
    franka_dexbotic,
    libero,
):
    register_embodiment(_build())
del _build
