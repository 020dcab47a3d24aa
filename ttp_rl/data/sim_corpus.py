"""The simulated robot part of the pre-training corpus (InternData-Tac-like), as a LeRobot dataset.

Scripted ManiSkill 3 episodes (CPU physx, one env; the scenes of
:mod:`ttp_rl.data.sim_corpus_scenes`, none of them an evaluated ttp_rl task) are recorded per
control step: the embodiment's unified state and action (through
:mod:`ttp_rl.envs.robot_io`), a square RGB camera image, and the contact patches between the
robot's hand / finger links and any non-robot actor (``scene.get_contacts()``). The patches are
written as the paper's episodic sidecar (:func:`ttp_rl.data.interndata_tac.write_sidecar`,
``<out>/sidecars/episode_<index:06d>.parquet``) and projected onto the MANO hand surface by
:func:`~ttp_rl.data.interndata_tac.convert_episode` (right arm active, left unavailable) into the
unified tactile ``[T, 2, 351]`` (hands in :data:`ttp_rl.keys.HAND_NAMES` order).

Frame ``t`` holds the observation before action ``t`` and that action; its contacts are those
of the physics step that produced the observation (none at ``t = 0``: after a reset SAPIEN still
reports the previous scene's last step). A sidecar patch is one SAPIEN contact point, in the robot root's frame (the sidecar's "world";
ManiSkill's world differs from it by the robot base pose, and the PhysX system's own frame by a
scene offset that depends on what the process simulated before, so raw PhysX positions are not
reproducible across processes); the tcp poses given to the conversion are in the same frame:

- position: the point; normal: SAPIEN's normal turned to point OUT of the hand toward
  the object (PhysX's normal points from ``bodies[1]`` into ``bodies[0]``, checked on a cube
  resting on the table: it reads +z with the cube as ``bodies[0]``);
- distance: SAPIEN's ``separation`` (m, < 0 penetrating);
- force: ``|impulse| / scene.timestep`` (N) of the last physics sub-step of the control step.

Points with no impulse are kept only within :data:`NEAR_DISTANCE` (near-surface pseudo-contact).
A scripted grasp that fails still gives a valid episode (logged, counted in the summary); a
simulator blow-up (non-finite state, pose or contact) skips the episode with a logged error
naming it, so no NaN is ever written.

CLI: ``python -m ttp_rl.data.sim_corpus --out DIR --episodes N --seed S`` (the last line of its
output is a JSON summary).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["SIM_VERSION", "NEAR_DISTANCE", "SimBlowUpError", "SimCorpusSummary", "SimEpisode",
           "sim_episodes", "generate_sim_corpus", "run_sim_corpus", "sidecar_path", "main"]  # fmt: skip

log = logging.getLogger(__name__)

#: the sim part's data version, in the corpus's cache name (ttp_rl.data.corpus.corpus_name): bump
#: it whenever what this module writes changes, so no cached corpus of the old data is reused
#: (2: patches and tcp poses in the robot root's frame, a frame's patches sorted by position)
SIM_VERSION = 2
#: zero-impulse contact points farther than this (m) are dropped (speculative contacts)
NEAR_DISTANCE = 0.005
CAMERA = "ego"
CONTROL_MODE = "pd_ee_pose"


class SimBlowUpError(RuntimeError):
    """The simulator produced a non-finite value (the message names the episode and frame)."""


@dataclass
class SimCorpusSummary:
    """What :func:`run_sim_corpus` wrote."""

    root: str
    episodes: int = 0
    frames: int = 0
    per_scene: dict[str, int] = field(default_factory=dict)
    failed_grasps: int = 0
    skipped_blowups: int = 0
    contact_frames: int = 0
    contact_frame_share: float = 0.0
    wall_s: float = 0.0


def sidecar_path(root: str | os.PathLike, episode: int) -> Path:
    """``<root>/sidecars/episode_<episode:06d>.parquet``."""
    return Path(root) / "sidecars" / f"episode_{episode:06d}.parquet"


def _episode_seed(seed: int, index: int) -> int:
    """The env reset seed of the corpus' ``index``-th episode attempt (independent of the count)."""
    return (int(seed) * 1_000_003 + int(index)) % (2**31 - 1)


def _make_env(scene, image_size: int, control_freq: int):
    from ttp_rl.envs.vulkan import import_sapien

    import_sapien()
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers the built-in envs)

    from ttp_rl.data.sim_corpus_scenes import INSPIRE_TILT_ENV_ID, register_inspire_tilt

    if scene.env_id == INSPIRE_TILT_ENV_ID:
        register_inspire_tilt()
    return gym.make(scene.env_id, num_envs=1, sim_backend="physx_cpu", render_backend="cpu",
                    obs_mode="rgb", control_mode=CONTROL_MODE, robot_uids=scene.robot_uid,
                    sensor_configs={"width": image_size, "height": image_size},
                    reconfiguration_freq=1, max_episode_steps=10_000,
                    sim_config={"control_freq": int(control_freq)})  # fmt: skip


def _pose_matrix(pose) -> np.ndarray:
    """A SAPIEN ``Pose`` -> float64 ``[4, 4]``."""
    return np.asarray(pose.to_transformation_matrix(), dtype=np.float64)


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def _frame_contacts(scene_px, hand: set[str], robot: set[str], dt: float) -> list[tuple]:
    """This physics step's hand contact points: ``(position [3], normal [3] out of the hand,
    separation, force)`` per kept point (world frame)."""
    out = []
    for contact in scene_px.get_contacts():
        n0, n1 = (b.entity.name for b in contact.bodies)
        if n0 in hand and n1 not in robot:
            sign = -1.0  # the normal points into bodies[0], the hand: turn it toward the object
        elif n1 in hand and n0 not in robot:
            sign = 1.0
        else:
            continue
        for point in contact.points:
            force = float(np.linalg.norm(point.impulse)) / dt
            sep = float(point.separation)
            if force > 0.0 or sep < NEAR_DISTANCE:
                out.append((np.asarray(point.position, np.float64),
                            sign * np.asarray(point.normal, np.float64), sep, force))  # fmt: skip
    return out


def _run_episode(env, scene, io, *, index: int, seed: int) -> dict:
    """One scripted episode -> its arrays (``state [T, native]``, ``action [T, native]``,
    ``image [T, H, W, 3]``, ``eef [T, 4, 4]``, ``patches``) and outcome."""
    import torch
    from mani_skill.utils.geometry.rotation_conversions import matrix_to_euler_angles

    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    io.bind(u)
    links = u.agent.robot.get_links()
    robot = {lk._objs[0].entity.name for lk in links}
    hand = {lk._objs[0].entity.name for lk in links if scene.hand_link(lk.name)}
    tcp_px, root_px = io.tcp_px, io.root_px
    dt = float(u.scene.timestep)
    start = scene.snapshot(u)
    rest_rot = _pose_matrix(tcp_px.entity_pose)[:3, :3]  # world tcp rotation at reset
    root_inv = np.linalg.inv(_pose_matrix(root_px.entity_pose))
    prev = (_pose_matrix(tcp_px.entity_pose)[:3, 3], 0.0, 0.0)  # (position, yaw, tilt)
    targets = []  # per step: (position, yaw, tilt, hand part)
    for phase in scene.plan(u):
        goal = (np.asarray(phase.position, np.float64), phase.yaw, phase.tilt)
        for k in range(1, phase.steps + 1):
            f = k / phase.steps
            targets.append((*(a + f * (b - a) for a, b in zip(prev, goal)), phase.hand))
        prev = goal
    states, actions, images, eefs = [], [], [], []
    frames, positions, normals, distances, forces = [], [], [], [], []
    for t, (pos, yaw, tilt, hand_cmd) in enumerate(targets):
        state = io.native_list()  # [native_dim]
        eef = _pose_matrix(tcp_px.entity_pose)  # [4, 4] world-from-tcp
        points = [] if t == 0 else _frame_contacts(u.scene, hand, robot, dt)
        # SAPIEN's contact order depends on the process's history: sort a frame's patches
        points.sort(key=lambda p: (*np.round(root_inv[:3, :3] @ p[0], 9).tolist(), p[2], p[3]))
        values = [*state, *eef.ravel(), *(v for p in points for v in (*p[0], *p[1], p[2], p[3]))]
        if not all(map(math.isfinite, values)):
            raise SimBlowUpError(f"episode {index} ({scene.name}, reset seed {seed}) frame {t}: "
                                 f"non-finite robot state, tcp pose or contact")
        for p in points:  # recorded in the robot root's frame (see the module docstring)
            frames.append(t)
            positions.append(root_inv[:3, :3] @ p[0] + root_inv[:3, 3])
            normals.append(root_inv[:3, :3] @ p[1])
            distances.append(p[2])
            forces.append(p[3])
        world = np.eye(4)
        world[:3, :3] = _rot_x(tilt) @ _rot_z(yaw) @ rest_rot
        world[:3, 3] = pos
        rel = root_inv @ world  # the target in the robot root frame
        euler = matrix_to_euler_angles(torch.as_tensor(rel[:3, :3]), "XYZ").tolist()
        action = torch.tensor([[*rel[:3, 3], *euler, *hand_cmd]], dtype=torch.float32)  # [1, A]
        native = io.from_controller(action, torch.tensor([state], dtype=torch.float32),
                                    control_mode=CONTROL_MODE)  # [1, native_dim]
        states.append(state)
        actions.append(native[0].numpy())
        images.append(obs["sensor_data"]["base_camera"]["rgb"][0].cpu().numpy())  # [H, W, 3]
        eefs.append(root_inv @ eef)  # root-from-tcp
        obs, *_ = env.step(action)
    success, note = scene.outcome(u, start)
    n = len(frames)
    return {
        "state": np.asarray(states, np.float32), "action": np.stack(actions).astype(np.float32),
        "image": np.stack(images).astype(np.uint8), "eef": np.stack(eefs),
        "patches": {"frame": np.asarray(frames, np.int64), "arm": ["right"] * n,
                    "position": np.asarray(positions, np.float64).reshape(n, 3),
                    "normal": np.asarray(normals, np.float64).reshape(n, 3),
                    "distance": np.asarray(distances, np.float64),
                    "force": np.asarray(forces, np.float64)},
        "success": success, "note": note,
    }  # fmt: skip


@dataclass(frozen=True)
class SimEpisode:
    """One recorded episode: the writer's ``frames`` (no MANO features), its instruction
    ``task``, ``embodiment``, scene name, the sidecar ``patches`` (:func:`write_sidecar`'s
    columns) and the scripted outcome (``success``, ``note``)."""

    frames: dict
    task: str
    embodiment: str
    scene: str
    patches: dict
    success: bool
    note: str


def sim_episodes(*, episodes: int, seed: int, image_size: int = 64,
                 scenes: Sequence[str] | None = None, summary: SimCorpusSummary | None = None,
                 control_freq: int = 20):
    """Yield :class:`SimEpisode` s of ``episodes`` attempts: attempt ``i`` runs scene
    ``scenes[i % len(scenes)]`` (default: every scene of
    :data:`~ttp_rl.data.sim_corpus_scenes.SCENES`) from reset seed ``f(seed, i)``; a blown-up
    attempt is skipped (logged, counted in ``summary``), so fewer may come out. The tactile
    frames are the sidecar's patches projected onto MANO (:func:`convert_episode`);
    ``control_freq``: control steps (= frames) per second, a divisor of the 100 Hz physics
    (ManiSkill's default 20; the corpus records at the human data's 10)."""
    import torch

    from ttp_rl.data import lerobot_format as lf
    from ttp_rl.data.interndata_tac import convert_episode
    from ttp_rl.data.sim_corpus_scenes import SCENES
    from ttp_rl.envs.robot_io import make_robot_io
    from ttp_rl.hand import make_hand_model
    from ttp_rl.keys import HAND_NAMES
    from ttp_rl.spaces.embodiments import get_embodiment
    from ttp_rl.spaces.taxels import load_taxel_layout

    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if not isinstance(image_size, int) or image_size < 8:
        raise ValueError(f"image_size must be an int >= 8, got {image_size!r}")
    names = list(scenes or SCENES)
    unknown = sorted(set(names) - set(SCENES))
    if unknown:
        raise KeyError(f"unknown scene(s) {unknown}; known scenes: {list(SCENES)}")
    models = {s: make_hand_model(s) for s in HAND_NAMES}
    layouts = {s: load_taxel_layout(side=s) for s in HAND_NAMES}
    left, right = HAND_NAMES.index("left"), HAND_NAMES.index("right")
    envs: dict[str, tuple] = {}
    try:
        for i in range(episodes):
            scene = SCENES[names[i % len(names)]]
            if scene.name not in envs:
                io = make_robot_io(scene.embodiment, scene.robot_uid, CONTROL_MODE)
                envs[scene.name] = (_make_env(scene, image_size, control_freq), io)
            env, io = envs[scene.name]
            try:
                ep = _run_episode(env, scene, io, index=i, seed=_episode_seed(seed, i))
            except SimBlowUpError as err:
                log.error("skipping episode attempt %d: %s", i, err)
                if summary is not None:
                    summary.skipped_blowups += 1
                continue
            if not ep["success"]:
                log.warning("episode attempt %d (%s): the scripted grasp failed: %s (kept: robot "
                            "data has failures)", i, scene.name, ep["note"])
            T = len(ep["state"])
            patches = {k: np.asarray(v) for k, v in ep["patches"].items()}  # the sidecar's
            tactile, available = convert_episode(
                patches, num_frames=T, eef_poses={"right": torch.as_tensor(ep["eef"])},
                active_arms=("right",), hand_models=models, layouts=layouts, snap=True,
            )  # tactile [T, 2, 351], available [T, 2]
            emb = get_embodiment(scene.embodiment)
            frames = {
                lf.image_feature(CAMERA): ep["image"],
                lf.STATE: emb.to_unified(torch.from_numpy(ep["state"])).numpy(),  # [T, 200]
                lf.STATE_MASK: emb.state_mask().expand(T, -1).numpy(),
                lf.ACTION: emb.to_unified(torch.from_numpy(ep["action"])).numpy(),
                lf.ACTION_MASK: emb.action_mask().expand(T, -1).numpy(),
                lf.TACTILE_LEFT: tactile[:, left].numpy(),
                lf.TACTILE_RIGHT: tactile[:, right].numpy(),
                lf.TACTILE_AVAILABLE: available.numpy(),
            }  # fmt: skip
            yield SimEpisode(frames, scene.instruction, scene.embodiment, scene.name,
                             ep["patches"], bool(ep["success"]), ep["note"])
    finally:
        for env, _ in envs.values():
            env.close()


def run_sim_corpus(out: str | os.PathLike, *, episodes: int, seed: int, image_size: int = 64,
                   overwrite: bool = False, scenes: Sequence[str] | None = None) -> SimCorpusSummary:
    """Generate the corpus (see the module docstring and :func:`sim_episodes`) into the LeRobot
    dataset folder ``out`` with its sidecars; returns what was written."""
    from ttp_rl.data import lerobot_format as lf
    from ttp_rl.data.interndata_tac import write_sidecar
    from ttp_rl.data.writer import LeRobotWriter

    t0 = time.perf_counter()
    names = list(scenes) if scenes else None
    summary = SimCorpusSummary(root=str(out))
    features = lf.tactile_features(cameras={CAMERA: (image_size, image_size)})
    writer = LeRobotWriter(out, fps=20.0, features=features, robot_type="sim_corpus",
                           overwrite=overwrite)  # ManiSkill's 20 Hz control rate
    for ep in sim_episodes(episodes=episodes, seed=seed, image_size=image_size, scenes=names,
                           summary=summary):
        index = writer.add_episode(ep.frames, task=ep.task, embodiment=ep.embodiment)
        write_sidecar(sidecar_path(out, index), ep.patches)
        T = len(ep.frames[lf.STATE])
        contact = np.unique(ep.patches["frame"][ep.patches["force"] > 0]).size
        log.info("episode %d (%s): %d frames, %d patches, %d contact frames, %s", index, ep.scene,
                 T, len(ep.patches["frame"]), contact, ep.note)
        summary.episodes += 1
        summary.frames += T
        summary.contact_frames += contact
        summary.per_scene[ep.scene] = summary.per_scene.get(ep.scene, 0) + 1
        summary.failed_grasps += int(not ep.success)
    writer.finalize()
    summary.contact_frame_share = summary.contact_frames / max(summary.frames, 1)
    summary.wall_s = round(time.perf_counter() - t0, 2)
    return summary


def generate_sim_corpus(out: str | os.PathLike, *, episodes: int, seed: int, image_size: int = 64,
                        overwrite: bool = False) -> Path:
    """Write ``episodes`` scripted episodes (deterministic for ``seed``) into the LeRobot dataset
    folder ``out`` (sidecars in ``out/sidecars``); returns ``out``. See :func:`run_sim_corpus`."""
    summary = run_sim_corpus(out, episodes=episodes, seed=seed, image_size=image_size,
                             overwrite=overwrite)
    return Path(summary.root)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ttp_rl.data.sim_corpus", description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="the dataset folder to create")
    parser.add_argument("--episodes", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--scenes", nargs="*", default=None, help="scene names (default: all)")
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    summary = run_sim_corpus(args.out, episodes=args.episodes, seed=args.seed,
                             image_size=args.image_size, overwrite=args.overwrite,
                             scenes=args.scenes)
    sys.stdout.write(json.dumps(asdict(summary)) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
