"""ManiSkill agent ``"panda_inspire_right"``: the panda arm with the Inspire RH56DFX right hand.

The paper's dexterous embodiment is a Franka / Realman arm carrying an Inspire RH56DFTP hand.
ManiSkill 3.0.1 bundles the Inspire RH56DFX hand (the RH56DFTP's kinematics, without its tactile
arrays; those are placed by :mod:`ttp_rl.envs.robots.inspire_arrays`) but no arm with it, so here
**ManiSkill's panda arm stands in for the paper's Franka / Realman arm**: its 7 joints and links
``panda_link0..8`` (``panda_v2.urdf``, no gripper), the right hand fixed at the flange
``panda_link8``. :func:`build_panda_inspire_urdf` composes the description from the two bundled
URDFs (this builder code is the arm + hand description authored in the repo) and
:func:`write_panda_inspire_urdf` caches it under ``$TTP_RL_CACHE/robots`` (default
``~/.cache/ttp_rl/robots``), named by the hash of its content, so a changed builder writes a new
file. The agent's ``urdf_path`` is that file, written when this module is imported.

**Mount.** The hand's root ``right_hand_wrist_base_link`` hangs on ``panda_link8`` by the fixed
``panda_inspire_mount_joint``: the palm faces the flange's +z (its back lies on the flange
plane), the fingers point along the panda hand's +x (``panda_link8`` turned -45 deg about z, as
``panda_hand``), and the flange axis passes through the tcp. At the ``rest`` keyframe the palm
faces down and the fingers point away from the robot base, like the panda gripper. The hand's
two wrist joints (``right_hand_wrist_pitch_joint`` / ``_yaw_joint``) are made *fixed* at 0: the
arm orients the hand.

**TCP.** ``panda_inspire_tcp`` (fixed to ``right_hand_hand_base_link``) lies in front of the
palm centre: on the hand base's x = 0 line (between the middle and ring finger roots), 6 cm
distal of the wrist joint (the finger roots are at 10.5 cm), 3.2 cm in front of the palm
surface, 7.7 cm from the flange along its axis (hand-base frame ``(0, 0.06, 0.05)`` m,
:data:`TCP_IN_HAND_BASE`). Its axes are those of ManiSkill's ``panda_hand_tcp``: z out of the
palm, x toward the fingertips; at ``rest`` it sits at ``(0.615, 0, 0.196)`` in the root frame
with the rotation ``(w, x, y, z) = (0, 1, 0, 0)``, as the panda gripper's tcp.

**Joints** (limits from the bundled URDF, :data:`HAND_JOINT_LIMITS`; rad). Every driven hand
joint is *open at its upper limit 0 and closed at its lower limit*:

====================================== ============= ======================================
joint                                  limits        upper 0 (open) -> lower (closed)
====================================== ============= ======================================
``right_hand_thumb_CMC_yaw_joint``     [-1.309, 0]   thumb beside the palm (abducted) ->
                                                     rotated across it, opposing the fingers
``right_hand_thumb_CMC_pitch_joint``   [-0.480, 0]   thumb straight -> flexed (its MCP / IP
                                                     mimic joints follow)
``right_hand_{finger}_MCP_joint``      [-1.34, 0]    finger straight -> curled into the palm
====================================== ============= ======================================

Mimic joints (passive, driven by PhysX fixed tendons that SAPIEN's URDF loader makes from the
``<mimic>`` tags; ManiSkill's ``PassiveControllerConfig`` with its damping 0.001):
``{finger}_PIP = 1.06399 MCP - 0.167348``, ``thumb_MCP = 1.3333 CMC_pitch - 0.0814``,
``thumb_IP = 0.5 thumb_MCP``. The Inspire hand has been seen to turn NaN within 10 steps when
reset at qpos 0, so the ``rest`` keyframe starts the mimic joints at the offsets of ManiSkill's
``FixedInspireHandRight.keyframes["palm_side"]`` (:data:`HAND_REST_QPOS`); its thumb IP value
(-0.0723) is not ``0.5 thumb_MCP`` (-0.0407), and the tendon pulls it there in the first step.

**Controllers** (the dict order is the action layout; arm first, then the 6 hand joints in
:data:`HAND_DRIVEN_JOINTS` order: thumb CMC yaw, thumb CMC pitch, index, middle, ring, pinky
MCP; hand targets are absolute joint positions in rad, unnormalised, each control step's held
target moving at most ``hand_max_delta`` = 0.05 rad toward the command
(:mod:`ttp_rl.envs.robots.rate_limited`: larger jumps make the mimic tendons diverge)):

- ``pd_ee_pose``: ``[12]`` = the tcp's absolute target pose in the robot root frame
  (``panda_link0``): position (m, 3) and intrinsic XYZ Euler angles (rad, 3;
  ``euler_angles_to_matrix(.., "XYZ")``), as ManiSkill panda's ``pd_ee_pose`` (same gains,
  ``normalize_action=False``, ``use_target=False``), then the 6 hand joints;
- ``pd_joint_pos``: ``[13]`` = the 7 arm joint targets, then the 6 hand joints.

Self collisions are disabled (as ManiSkill's Inspire agents do); the hand links carry the
friction-2.0 material of ManiSkill's ``FloatingInspireHandRight``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ttp_rl.envs.vulkan import cache_dir

__all__ = [
    "ARM_JOINTS",
    "ACTIVE_JOINTS",
    "HAND_DRIVEN_JOINTS",
    "HAND_MIMIC_JOINTS",
    "HAND_JOINT_LIMITS",
    "HAND_REST_QPOS",
    "ARM_REST_QPOS",
    "TCP_LINK",
    "TCP_IN_HAND_BASE",
    "HAND_ROOT_LINK",
    "HAND_BASE_LINK",
    "maniskill_asset_dir",
    "build_panda_inspire_urdf",
    "write_panda_inspire_urdf",
    "PandaInspireRight",
]

logger = logging.getLogger(__name__)

_PANDA_URDF = "robots/panda/panda_v2.urdf"
_HAND_URDF = "robots/inspire_hand/RH56DFX-2LR/urdf/inspire_hand_right.urdf"
_P = "right_hand_"

#: The panda's 7 arm joints (the first 7 action dims of ``pd_joint_pos``).
ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
#: The hand's 6 driven joints, in action order.
HAND_DRIVEN_JOINTS: tuple[str, ...] = (
    f"{_P}thumb_CMC_yaw_joint",
    f"{_P}thumb_CMC_pitch_joint",
    *(f"{_P}{f}_MCP_joint" for f in ("index", "middle", "ring", "pinky")),
)
#: The 6 mimic joints (passive controller).
HAND_MIMIC_JOINTS: tuple[str, ...] = (
    f"{_P}thumb_MCP_joint",
    f"{_P}thumb_IP_joint",
    *(f"{_P}{f}_PIP_joint" for f in ("index", "middle", "ring", "pinky")),
)
_WRIST_JOINTS = (f"{_P}wrist_pitch_joint", f"{_P}wrist_yaw_joint")  # made fixed at 0
HAND_ROOT_LINK = f"{_P}wrist_base_link"
HAND_BASE_LINK = f"{_P}hand_base_link"
#: The tcp link (``ee_link_name`` of ``pd_ee_pose``).
TCP_LINK = "panda_inspire_tcp"
#: tcp position in ``right_hand_hand_base_link``'s frame (m): x radial (toward the thumb),
#: y distal (toward the fingers), z out of the palm.
TCP_IN_HAND_BASE = (0.0, 0.06, 0.05)
#: the back of the palm (the base link hull's min z, m), laid on the flange plane
_PALM_BACK_Z = -0.0272

#: panda rest arm qpos (ManiSkill panda's ``rest`` keyframe).
ARM_REST_QPOS: tuple[float, ...] = (0.0, math.pi / 8, 0.0, -math.pi * 5 / 8, 0.0, math.pi * 3 / 4,
                                    math.pi / 4)  # fmt: skip
#: hand rest qpos by joint (open): driven joints 0, mimic joints at the values of ManiSkill's
#: ``FixedInspireHandRight.keyframes["palm_side"]`` (entries 8..13 of that articulation's order
#: index / middle / ring / pinky PIP, thumb MCP, thumb IP).
HAND_REST_QPOS: dict[str, float] = {
    **{j: 0.0 for j in HAND_DRIVEN_JOINTS},
    f"{_P}index_PIP_joint": -0.16734816,
    f"{_P}middle_PIP_joint": -0.16734803,
    f"{_P}ring_PIP_joint": -0.16734798,
    f"{_P}pinky_PIP_joint": -0.167348,
    f"{_P}thumb_MCP_joint": -0.08147363,
    f"{_P}thumb_IP_joint": -0.07234851,
}


# -- the description (numpy + xml only) --------------------------------------------------------
def maniskill_asset_dir() -> Path:
    """The installed mani_skill package's ``assets`` folder (found without importing it)."""
    spec = importlib.util.find_spec("mani_skill")
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError("mani_skill is not installed (pip install 'ttp_rl[sim]')")
    return Path(spec.origin).resolve().parent / "assets"


def _rpy_matrix(rpy) -> np.ndarray:
    """URDF ``rpy`` -> rotation ``[3, 3]`` (``Rz(y) Ry(p) Rx(r)``)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), \
        math.sin(y)  # fmt: skip
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])  # fmt: skip


def _matrix_rpy(m: np.ndarray) -> tuple[float, float, float]:
    """Rotation ``[3, 3]`` -> URDF ``rpy`` (inverse of :func:`_rpy_matrix`, away from pitch
    +-90 deg)."""
    p = math.asin(-max(-1.0, min(1.0, float(m[2, 0]))))
    return math.atan2(m[2, 1], m[2, 2]), p, math.atan2(m[1, 0], m[0, 0])


def _transform(xyz, rpy) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = _rpy_matrix(rpy), xyz
    return t


def _joint_origin(joint: ET.Element) -> np.ndarray:
    """``[4, 4]`` parent -> child transform of a URDF joint at position 0."""
    o = joint.find("origin")
    xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
    rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
    return _transform(xyz, rpy)


def _fmt(values) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def _fixed_joint(name: str, parent: str, child: str, t: np.ndarray) -> ET.Element:
    j = ET.Element("joint", name=name, type="fixed")
    ET.SubElement(j, "origin", xyz=_fmt(t[:3, 3]), rpy=_fmt(_matrix_rpy(t[:3, :3])))
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)
    return j


def _absolute_meshes(elem: ET.Element, base: Path) -> None:
    for mesh in elem.iter("mesh"):
        mesh.set("filename", os.path.normpath(base / mesh.get("filename")))


def _mount_transform(hand_joints: dict[str, ET.Element]) -> np.ndarray:
    """``[4, 4]`` ``panda_link8`` -> ``right_hand_wrist_base_link`` (see the module docstring)."""
    wb_hb = _joint_origin(hand_joints[_WRIST_JOINTS[0]]) @ _joint_origin(
        hand_joints[_WRIST_JOINTS[1]]
    )  # wrist base -> hand base, wrist joints at 0
    c, s = math.cos(-math.pi / 4), math.sin(-math.pi / 4)
    distal, normal = np.array([c, s, 0.0]), np.array([0.0, 0.0, 1.0])  # in panda_link8
    l8_hb = np.eye(4)
    l8_hb[:3, :3] = np.stack([np.cross(distal, normal), distal, normal], axis=1)
    anchor = np.array([TCP_IN_HAND_BASE[0], TCP_IN_HAND_BASE[1], _PALM_BACK_Z])  # -> flange
    l8_hb[:3, 3] = -l8_hb[:3, :3] @ anchor
    return l8_hb @ np.linalg.inv(wb_hb)


def build_panda_inspire_urdf(asset_dir: str | os.PathLike | None = None) -> str:
    """The panda + right Inspire hand URDF (text), mesh paths absolute into ``asset_dir``
    (default: :func:`maniskill_asset_dir`)."""
    assets = Path(asset_dir) if asset_dir is not None else maniskill_asset_dir()
    panda_path, hand_path = assets / _PANDA_URDF, assets / _HAND_URDF
    for path in (panda_path, hand_path):
        if not path.is_file():
            raise FileNotFoundError(f"bundled ManiSkill URDF {str(path)!r} is missing")
    panda, hand = ET.parse(panda_path).getroot(), ET.parse(hand_path).getroot()
    robot = ET.Element("robot", name="panda_inspire_right")
    robot.append(ET.Comment(" generated by ttp_rl.envs.robots.panda_inspire: do not edit "))
    arm_links = {f"panda_link{i}" for i in range(9)}
    for elem in panda:
        if (elem.tag == "link" and elem.get("name") in arm_links) or (
            elem.tag == "joint" and elem.find("child").get("link") in arm_links
        ):
            _absolute_meshes(elem, panda_path.parent)
            robot.append(elem)
    hand_joints = {j.get("name"): j for j in hand.iter("joint")}
    robot.append(_fixed_joint("panda_inspire_mount_joint", "panda_link8", HAND_ROOT_LINK,
                              _mount_transform(hand_joints)))  # fmt: skip
    for elem in hand:
        if elem.tag not in ("link", "joint"):
            continue
        if elem.get("name") in _WRIST_JOINTS:
            elem.set("type", "fixed")
            for child in [c for c in elem if c.tag in ("axis", "limit", "dynamics")]:
                elem.remove(child)
        _absolute_meshes(elem, hand_path.parent)
        robot.append(elem)
    robot.append(ET.Element("link", name=TCP_LINK))
    tcp = _transform(TCP_IN_HAND_BASE, (0.0, 0.0, math.pi / 2))  # x distal, z out of the palm
    robot.append(_fixed_joint("panda_inspire_tcp_joint", HAND_BASE_LINK, TCP_LINK, tcp))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def write_panda_inspire_urdf(directory: str | os.PathLike | None = None) -> Path:
    """Write :func:`build_panda_inspire_urdf` into ``directory`` (default
    ``cache_dir() / "robots"``) as ``panda_inspire_right-<sha256[:16]>.urdf``, atomically (a
    temporary file, then ``os.replace``); an existing file of that name is reused."""
    text = build_panda_inspire_urdf()
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = Path(directory) if directory is not None else cache_dir() / "robots"
    path = folder / f"panda_inspire_right-{digest}.urdf"
    if path.is_file():
        return path
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".panda_inspire_right-", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    logger.info("wrote the panda + Inspire URDF to %s", path)
    return path


def _joint_limits(urdf: Path, names) -> dict[str, tuple[float, float]]:
    joints = {j.get("name"): j.find("limit") for j in ET.parse(urdf).getroot().iter("joint")}
    return {n: (float(joints[n].get("lower")), float(joints[n].get("upper"))) for n in names}


#: (lower = closed, upper = open) of each driven hand joint (rad), read from the bundled URDF:
#: thumb CMC yaw (-1.309, 0), thumb CMC pitch (-0.480, 0), each finger MCP (-1.34, 0).
HAND_JOINT_LIMITS: dict[str, tuple[float, float]] = _joint_limits(
    maniskill_asset_dir() / _HAND_URDF, HAND_DRIVEN_JOINTS
)

# -- the ManiSkill agent -------------------------------------------------------------------------
from ttp_rl.envs.vulkan import import_sapien  # noqa: E402

sapien = import_sapien()

from mani_skill.agents.base_agent import BaseAgent, Keyframe  # noqa: E402
from mani_skill.agents.controllers import (  # noqa: E402
    PassiveControllerConfig,
    PDEEPoseControllerConfig,
    PDJointPosControllerConfig,
)
from mani_skill.agents.registration import register_agent  # noqa: E402
from mani_skill.utils import sapien_utils  # noqa: E402

from ttp_rl.envs.robots.rate_limited import RateLimitedJointPosControllerConfig  # noqa: E402

#: The articulation's active joints in SAPIEN's order (checked when the agent loads): the
#: ``rest`` keyframe's qpos is laid out in it.
ACTIVE_JOINTS: tuple[str, ...] = (
    *ARM_JOINTS,
    f"{_P}thumb_CMC_yaw_joint",
    *(f"{_P}{f}_MCP_joint" for f in ("index", "middle", "ring", "pinky")),
    f"{_P}thumb_CMC_pitch_joint",
    *(f"{_P}{f}_PIP_joint" for f in ("index", "middle", "ring", "pinky")),
    f"{_P}thumb_MCP_joint",
    f"{_P}thumb_IP_joint",
)
_REST = {**dict(zip(ARM_JOINTS, ARM_REST_QPOS)), **HAND_REST_QPOS}
_FINGER_LINKS = ("hand_base_link", "thumb_distal", "thumb_metacarpal", "thumb_proximal",
                 *(f"{f}_{s}" for f in ("index", "middle", "ring", "pinky")
                   for s in ("proximal", "middle")))  # fmt: skip


@register_agent()
class PandaInspireRight(BaseAgent):
    """The panda arm with the Inspire RH56DFX right hand (see the module docstring)."""

    uid = "panda_inspire_right"
    urdf_path = str(write_panda_inspire_urdf())
    urdf_config = dict(
        _materials=dict(finger=dict(static_friction=2.0, dynamic_friction=2.0, restitution=0.0)),
        link={
            f"{_P}{n}": dict(material="finger", patch_radius=0.1, min_patch_radius=0.1)
            for n in _FINGER_LINKS
        },
    )
    disable_self_collisions = True
    keyframes = dict(
        rest=Keyframe(
            qpos=np.array([_REST[j] for j in ACTIVE_JOINTS], dtype=np.float32),  # [19]
            pose=sapien.Pose(),
        )
    )
    arm_joint_names = list(ARM_JOINTS)
    hand_joint_names = list(HAND_DRIVEN_JOINTS)
    ee_link_name = TCP_LINK
    arm_stiffness, arm_damping, arm_force_limit = 1e3, 1e2, 100
    hand_stiffness, hand_damping, hand_force_limit = 1e3, 1e2, 20
    #: the most a hand joint's target moves per control step (rad; rate_limited's docstring)
    hand_max_delta = 0.05

    @property
    def _controller_configs(self):
        arm_pd_joint_pos = PDJointPosControllerConfig(
            self.arm_joint_names, lower=None, upper=None, stiffness=self.arm_stiffness,
            damping=self.arm_damping, force_limit=self.arm_force_limit, normalize_action=False,
        )  # fmt: skip
        arm_pd_ee_pose = PDEEPoseControllerConfig(
            joint_names=self.arm_joint_names, pos_lower=-2.0, pos_upper=2.0,
            stiffness=self.arm_stiffness, damping=self.arm_damping,
            force_limit=self.arm_force_limit, ee_link=self.ee_link_name, urdf_path=self.urdf_path,
            use_delta=False, normalize_action=False,
        )  # fmt: skip
        hand = RateLimitedJointPosControllerConfig(
            self.hand_joint_names, lower=None, upper=None, stiffness=self.hand_stiffness,
            damping=self.hand_damping, force_limit=self.hand_force_limit, normalize_action=False,
            max_delta=self.hand_max_delta,
        )  # fmt: skip
        # NOTE: ManiSkill's Inspire agents need this damping for PhysX to simulate the tendons
        passive = PassiveControllerConfig(list(HAND_MIMIC_JOINTS), damping=0.001, force_limit=20)
        return dict(
            pd_ee_pose=dict(arm=arm_pd_ee_pose, hand=hand, passive=passive),
            pd_joint_pos=dict(arm=arm_pd_joint_pos, hand=hand, passive=passive),
        )

    def _after_loading_articulation(self):
        names = tuple(j.name for j in self.robot.active_joints)
        if names != ACTIVE_JOINTS:
            raise RuntimeError(
                f"{self.uid}: SAPIEN ordered the active joints {list(names)}, expected "
                f"{list(ACTIVE_JOINTS)} (the rest keyframe's layout)"
            )

    def _after_init(self):
        self.tcp = sapien_utils.get_obj_by_name(self.robot.get_links(), self.ee_link_name)

    @property
    def tcp_pos(self):
        """``[B, 3]`` tcp position (world)."""
        return self.tcp.pose.p

    @property
    def tcp_pose(self):
        """The tcp pose (world, batched ``Pose``)."""
        return self.tcp.pose
