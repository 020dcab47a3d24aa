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

:func:`register_embodiment` appends more (e.g. a simulated robot) with the next ids, and
:func:`load_embodiment` / ``get_embodiment("path/to/my_robot.yaml")`` a robot of your own from an
embodiment file (:mod:`ttp_rl.spaces.embodiment_file`); never reorder the built-ins: ids are
stored in datasets and checkpoints. The built-ins are embodiment files too
(``ttp_rl/assets/embodiments/<name>.yaml``, each documenting its native layout; a single arm is
the right arm: slots ``eef_*``, ``arm_joint_position``, ``dexhand_position``,
``gripper_position``). Rotations are axis-angle (the slot table's convention).

Examples:
    >>> import torch
    >>> emb = get_embodiment("franka_gripper")
    >>> u = emb.to_unified(torch.randn(4, emb.native_dim))  # [4, 200]
    >>> emb.from_unified(u).shape, embodiment_id("franka_gripper"), embodiment_name(3)
    (torch.Size([4, 14]), 3, 'franka_gripper')
"""

from __future__ import annotations

import os

import torch

from ttp_rl.spaces.adapter import Embodiment
from ttp_rl.spaces.embodiment_file import BUILTIN_DIR, is_embodiment_path, read_embodiment_file

__all__ = [
    "EMBODIMENTS",
    "register_embodiment",
    "get_embodiment",
    "embodiment_id",
    "embodiment_name",
    "mask_table",
    "load_embodiment",
    "BUILTIN_EMBODIMENTS",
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


def get_embodiment(name: str | os.PathLike) -> Embodiment:
    """The registered embodiment ``name``, or the one an embodiment file at path ``name``
    (``.yaml`` / ``.yml``) describes (:func:`load_embodiment`); unknown names raise ``KeyError``
    listing the known ones."""
    if is_embodiment_path(name):
        return load_embodiment(name)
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

#: The built-in platforms, in registration (= id) order; each is described by
#: ``ttp_rl/assets/embodiments/<name>.yaml`` (the file documents its native layout).
BUILTIN_EMBODIMENTS: tuple[str, ...] = (
    "human_mano",
    "franka_inspire",
    "realman_dual_inspire",
    "franka_gripper",
    "franka_dexbotic",
    "libero",
)


def load_embodiment(path: str | os.PathLike) -> Embodiment:
    """The embodiment an embodiment file describes (:mod:`ttp_rl.spaces.embodiment_file`),
    registered under its name (the next id) unless the same description already is; another
    embodiment of that name raises ``ValueError`` naming the file."""
    emb = read_embodiment_file(path)
    known = EMBODIMENTS.get(emb.name)
    if known is None:
        return register_embodiment(emb)
    if known != emb:
        raise ValueError(f"{path}: embodiment {emb.name!r} is already registered (id "
                         f"{embodiment_id(emb.name)}) with another description; rename it")
    return known


for _name in BUILTIN_EMBODIMENTS:
    register_embodiment(read_embodiment_file(BUILTIN_DIR / f"{_name}.yaml"))
del _name
