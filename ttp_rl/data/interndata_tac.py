"""InternData-Tac: contact-patch sidecars of robot episodes -> unified MANO-surface tactile.

The paper (Sec. "Tactile-Augmented InternData-Tac") records, next to each simulated robot
episode, an episodic sidecar of contact patches (position, normal, distance, force); the patches
of each arm are transformed into the MANO frame through the unified EEF-to-world transform
``T^W_U(t)`` and a calibrated MANO-root-to-EEF transform ``T^U_M`` (``T^W_M(t) = T^W_U(t) T^U_M``),
spread onto the hand vertices by a Gaussian kernel, turned into local pressure, and near-surface
zero-force patches give a distance-decayed pseudo-contact. Inactive arms are ignored (tactile
availability False), not zero-filled. The kernel and pseudo-contact operator is
:func:`ttp_rl.spaces.tactile.patches_to_taxels`; this module is the pipeline around it.

Sidecar format (ttp_rl's own; one parquet file per episode, one row per contact patch, all
quantities in the WORLD frame, SI units):

=========== ======= ===========================================================================
column      type    meaning
=========== ======= ===========================================================================
frame       int64   frame index in the episode, ``0 <= frame < T``
arm         string  ``"left"`` or ``"right"``
position_x  float64 patch centre (m), likewise ``position_y``, ``position_z``
normal_x    float64 contact normal pointing OUT of the end effector towards the object (need
                    not be unit), likewise ``normal_y``, ``normal_z``
distance    float64 signed gap between end effector and object (m; < 0 penetrating)
force       float64 normal force magnitude (N, >= 0); 0 for speculative / near patches
=========== ======= ===========================================================================

Frames without rows have no contact. :func:`write_sidecar` writes this format.

Patches on a gripper do not lie on the MANO surface after the rigid transform, so by default
(``snap=True``) each patch is projected onto the hand: moved to the nearest covered MANO vertex
(one carrying a taxel) with that vertex's normal. This is ttp_rl's reading of the paper's
"project the collected contact patches onto a shared MANO hand surface".
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ttp_rl.data.primitives import invert_pose, transform_points
from ttp_rl.keys import HAND_NAMES, NUM_HANDS, NUM_TAXELS

__all__ = [
    "SIDECAR_COLUMNS",
    "PatchTable",
    "read_sidecar",
    "write_sidecar",
    "default_eef_from_mano",
    "patches_to_mano_frame",
    "convert_episode",
]

log = logging.getLogger(__name__)

#: column -> numpy dtype kind of the sidecar format.
SIDECAR_COLUMNS: dict[str, str] = {
    "frame": "i",
    "arm": "U",
    **{f"position_{a}": "f" for a in "xyz"},
    **{f"normal_{a}": "f" for a in "xyz"},
    "distance": "f",
    "force": "f",
}

PatchTable = dict[str, np.ndarray]


def write_sidecar(path: str | os.PathLike, patches: Mapping[str, Any]) -> Path:
    """Write a sidecar parquet file.

    Args:
        path: the ``.parquet`` file to write.
        patches: ``frame [P]``, ``arm [P]`` (str), ``position [P, 3]``, ``normal [P, 3]``,
            ``distance [P]``, ``force [P]``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    pos = np.asarray(patches["position"], dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(patches["normal"], dtype=np.float64).reshape(-1, 3)
    cols = {
        "frame": pa.array(np.asarray(patches["frame"], dtype=np.int64)),
        "arm": pa.array([str(a) for a in patches["arm"]], type=pa.string()),
    }
    for i, a in enumerate("xyz"):
        cols[f"position_{a}"] = pa.array(pos[:, i])
    for i, a in enumerate("xyz"):
        cols[f"normal_{a}"] = pa.array(nrm[:, i])
    cols["distance"] = pa.array(np.asarray(patches["distance"], dtype=np.float64))
    cols["force"] = pa.array(np.asarray(patches["force"], dtype=np.float64))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), path)
    return path


def read_sidecar(path: str | os.PathLike, *, num_frames: int) -> PatchTable:
    """Read and check one episode's sidecar.

    Args:
        path: the parquet file.

    Keyword Args:
        num_frames: the episode length ``T`` (frames must lie in ``[0, T)``).

    Returns:
        ``frame [P]`` int64, ``arm [P]`` str, ``position [P, 3]``, ``normal [P, 3]``,
        ``distance [P]``, ``force [P]`` (float64).

    Raises:
        ValueError: a missing column, or a bad value (naming the file, row, frame and column).
    """
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    missing = [c for c in SIDECAR_COLUMNS if c not in table.column_names]
    if missing:
        raise ValueError(
            f"{path}: sidecar lacks column(s) {missing}; expected {list(SIDECAR_COLUMNS)}"
        )
    raw = {c: table.column(c).to_numpy(zero_copy_only=False) for c in SIDECAR_COLUMNS}
    frame = raw["frame"]
    if frame.dtype.kind not in "iu":
        raise ValueError(f"{path}: column 'frame' must be integer, got {frame.dtype}")
    out: PatchTable = {
        "frame": frame.astype(np.int64),
        "arm": np.asarray([str(a) for a in raw["arm"]], dtype=str),
        "position": np.stack([raw[f"position_{a}"] for a in "xyz"], 1).astype(np.float64),
        "normal": np.stack([raw[f"normal_{a}"] for a in "xyz"], 1).astype(np.float64),
        "distance": raw["distance"].astype(np.float64),
        "force": raw["force"].astype(np.float64),
    }

    def bad(rows: np.ndarray, column: str, what: str) -> None:
        r = int(np.flatnonzero(rows)[0])
        value = out[column][r]
        raise ValueError(
            f"{path}: row {r} (frame {int(out['frame'][r])}) column {column!r}: {what}, got "
            f"{value!r} ({int(rows.sum())} bad row(s))"
        )

    rows = (out["frame"] < 0) | (out["frame"] >= num_frames)
    if rows.any():
        bad(rows, "frame", f"expected a frame index in [0, {num_frames})")
    rows = ~np.isin(out["arm"], HAND_NAMES)
    if rows.any():
        bad(rows, "arm", f"expected one of {HAND_NAMES}")
    for column in ("position", "normal", "distance", "force"):
        values = out[column].reshape(len(frame), -1)
        rows = ~np.isfinite(values).all(axis=1)
        if rows.any():
            bad(rows, column, "expected finite values")
    rows = out["force"] < 0
    if rows.any():
        bad(rows, "force", "expected a force magnitude >= 0 N")
    rows = np.linalg.norm(out["normal"], axis=1) < 1e-12
    if rows.any():
        bad(rows, "normal", "expected a non-zero normal")
    return out


def default_eef_from_mano(model: torch.nn.Module, *, hand_pose: torch.Tensor | None = None) -> torch.Tensor:
    """A default calibration ``T^U_M`` (maps MANO-frame points to EEF-frame points,
    ``p_U = T^U_M p_M``), float ``[4, 4]``.

    Puts the MANO palm centre (mean of the wrist and the four finger MCP joints) at the EEF
    origin, the palm normal along the EEF ``+z`` axis (the tool frame's approach axis, where
    contacts happen) and the fingers along EEF ``+x``. Replace it with a measured calibration
    for a specific gripper.

    Args:
        model: the MANO-interface hand model (its rest keypoints define the frame).

    Keyword Args:
        hand_pose: float ``[45]`` the hand articulation used for the projection (default zeros).
    """
    pose = torch.zeros(45) if hand_pose is None else hand_pose.float()
    with torch.no_grad():
        out = model(betas=torch.zeros(1, 10), hand_pose=pose[None])
    j = out.joints[0].double()  # [21, 3]
    centre = j[[0, 1, 4, 7, 10]].mean(0)
    forward = torch.nn.functional.normalize(j[4] - j[0], dim=0)
    across = j[1] - j[7]
    side = str(getattr(model, "side", "right"))
    normal = torch.linalg.cross(across, forward) if side == "right" else torch.linalg.cross(forward, across)
    normal = torch.nn.functional.normalize(normal - forward * (normal @ forward), dim=0)
    rot_m = torch.stack([forward, torch.linalg.cross(normal, forward), normal], 1)  # MANO axes
    mano_to_eef = torch.eye(4, dtype=torch.float64)
    mano_to_eef[:3, :3] = rot_m.T  # MANO coords -> EEF coords (x fingers, z palm normal)
    mano_to_eef[:3, 3] = -(rot_m.T @ centre)
    return mano_to_eef.float()


def patches_to_mano_frame(
    position: torch.Tensor,
    normal: torch.Tensor,
    world_from_eef: torch.Tensor,
    eef_from_mano: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """World-frame patches to the MANO root frame: ``p_M = (T^W_U T^U_M)^{-1} p_W``.

    Args:
        position: float ``[*B, P, 3]`` (world); normal: float ``[*B, P, 3]`` (world).
        world_from_eef: float ``[*B, 4, 4]`` the EEF pose ``T^W_U``.
        eef_from_mano: float ``[4, 4]`` or ``[*B, 4, 4]`` the calibration ``T^U_M``.

    Returns:
        ``(position [*B, P, 3], normal [*B, P, 3])`` in the MANO frame.
    """
    mano_from_world = invert_pose(world_from_eef @ eef_from_mano)  # [*B, 4, 4]
    pos = transform_points(mano_from_world, position)
    nrm = normal @ mano_from_world[..., :3, :3].transpose(-1, -2)  # rotate only
    return pos, nrm


def convert_episode(
    patches: PatchTable,
    *,
    num_frames: int,
    eef_poses: Mapping[str, torch.Tensor],
    active_arms: Sequence[str],
    hand_models: Mapping[str, torch.nn.Module],
    layouts: Mapping[str, Any],
    calibration: Mapping[str, torch.Tensor] | None = None,
    hand_pose: Mapping[str, torch.Tensor] | None = None,
    snap: bool = True,
    **projector_kwargs: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One episode's sidecar patches -> unified tactile ``[T, hands, 351]`` and availability.

    Args:
        patches: from :func:`read_sidecar`.

    Keyword Args:
        num_frames: ``T``.
        eef_poses: arm -> float ``[T, 4, 4]`` world-from-EEF per frame, for each active arm.
        active_arms: the arms the robot configuration uses (e.g. ``("right",)`` for a single-arm
            Lift2 episode). Other arms get availability False; their patches are ignored (and
            reported in the log).
        hand_models: arm -> MANO-interface hand model of that side.
        layouts: arm -> taxel layout of that side.
        calibration: arm -> ``T^U_M`` float ``[4, 4]`` (default :func:`default_eef_from_mano`).
        hand_pose: arm -> float ``[45]`` or ``[T, 45]`` MANO articulation of the hand the patches
            are projected on (default zeros: the model's mean hand).
        snap: project each patch onto the nearest covered MANO vertex (see module docstring).
        **projector_kwargs: passed to :func:`ttp_rl.spaces.tactile.patches_to_taxels`
            (``sigma``, ``pressure_ref``, ``near_distance``, ...).

    Returns:
        ``(tactile [T, hands, 351] in [0, 1], available [T, hands] bool)``, hands in
        :data:`~ttp_rl.keys.HAND_NAMES` order.
    """
    from ttp_rl.spaces.tactile import mesh_vertex_normals, patches_to_taxels

    unknown = sorted(set(active_arms) - set(HAND_NAMES))
    if unknown:
        raise ValueError(f"unknown active arm(s) {unknown!r}; expected a subset of {HAND_NAMES}")
    tactile = torch.zeros(num_frames, NUM_HANDS, NUM_TAXELS)
    available = torch.zeros(num_frames, NUM_HANDS, dtype=torch.bool)
    ignored = ~np.isin(patches["arm"], list(active_arms))
    if ignored.any():
        log.info("InternData-Tac: ignoring %d patch(es) of inactive arm(s) %s", int(ignored.sum()),
                 sorted(set(patches["arm"][ignored].tolist())))  # fmt: skip
    for arm in active_arms:
        for what, table in (("eef_poses", eef_poses), ("hand_models", hand_models), ("layouts", layouts)):
            if arm not in table:
                raise KeyError(f"convert_episode: no {what} entry for active arm {arm!r}")
        world_from_eef = torch.as_tensor(eef_poses[arm], dtype=torch.float32)
        if world_from_eef.shape != (num_frames, 4, 4):
            raise ValueError(
                f"eef_poses[{arm!r}] must have shape [T={num_frames}, 4, 4], got "
                f"{list(world_from_eef.shape)}"
            )
        model, layout = hand_models[arm], layouts[arm]
        pose = torch.zeros(45) if hand_pose is None or arm not in hand_pose else hand_pose[arm]
        pose = torch.as_tensor(pose, dtype=torch.float32).expand(num_frames, 45)
        calib = (calibration or {}).get(arm)
        calib = default_eef_from_mano(model) if calib is None else torch.as_tensor(calib).float()
        with torch.no_grad():
            verts = model(betas=torch.zeros(num_frames, 10), hand_pose=pose).vertices  # [T, 778, 3]
        vnormals = mesh_vertex_normals(verts, model.faces)  # [T, 778, 3]
        rows = np.flatnonzero(patches["arm"] == arm)
        frames = patches["frame"][rows]
        counts = np.bincount(frames, minlength=num_frames)
        p_max = max(int(counts.max()) if counts.size else 0, 1)
        # pad the patches to [T, P_max]: slot = rank of the row within its frame
        order = np.argsort(frames, kind="stable")
        rows, frames = rows[order], frames[order]
        slot = np.arange(len(rows)) - np.concatenate([[0], np.cumsum(counts)])[frames]
        position = torch.zeros(num_frames, p_max, 3)
        normal = torch.zeros(num_frames, p_max, 3)
        normal[..., 2] = 1.0  # padding: any non-zero normal
        distance = torch.zeros(num_frames, p_max)
        force = torch.zeros(num_frames, p_max)
        valid = torch.zeros(num_frames, p_max, dtype=torch.bool)
        f_idx, s_idx = torch.as_tensor(frames), torch.as_tensor(slot)
        position[f_idx, s_idx] = torch.as_tensor(patches["position"][rows], dtype=torch.float32)
        normal[f_idx, s_idx] = torch.as_tensor(patches["normal"][rows], dtype=torch.float32)
        distance[f_idx, s_idx] = torch.as_tensor(patches["distance"][rows], dtype=torch.float32)
        force[f_idx, s_idx] = torch.as_tensor(patches["force"][rows], dtype=torch.float32)
        valid[f_idx, s_idx] = True
        pos_m, nrm_m = patches_to_mano_frame(position, normal, world_from_eef, calib)
        if snap:
            covered = (layout.vertex_to_taxel >= 0).nonzero().squeeze(-1)  # [Vc]
            cand = verts[:, covered]  # [T, Vc, 3]
            nearest = torch.cdist(pos_m, cand).argmin(-1)  # [T, P]
            pos_m = torch.gather(cand, 1, nearest[..., None].expand(-1, -1, 3))
            nrm_m = torch.gather(vnormals[:, covered], 1, nearest[..., None].expand(-1, -1, 3))
        h = HAND_NAMES.index(arm)
        tactile[:, h] = patches_to_taxels(
            pos_m, nrm_m, force, distance, valid, verts, vnormals, layout, **projector_kwargs
        )
        available[:, h] = True
    return tactile, available
