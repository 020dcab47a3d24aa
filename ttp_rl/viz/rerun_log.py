"""A small logging layer over rerun-sdk: one control step at a time, on a ``step`` timeline.

:class:`RerunLogger` owns its own ``rerun.RecordingStream`` (never the global one, so a library
call does not clobber a user's recording) writing to an ``.rrd`` file (``path=``, no viewer or
network needed), a viewer it spawns (``spawn=True``) or a running viewer (``connect_url=``).
:meth:`RerunLogger.log_step` logs whatever it is given for one step; every argument is optional.
Entity paths (constants below; ``<side>`` is ``left`` / ``right``, ``<slot>`` an
:data:`~ttp_rl.spaces.action.ACTION_SLOTS` name)::

    camera/<name>                     Image, every camera view
    hands/measured/<side>             Mesh3D, posed hand, measured touch as vertex colours
    hands/predicted/<side>            Mesh3D, beside it: the predicted touch (chunk step
                                      ``chunk_index``) on the hand posed by the predicted action
    tactile/predicted_chunk/<side>    Image [K, 351]: the whole predicted tactile chunk
    tactile/target_chunk/<side>       Image [K, 351]: the target chunk, when given
    trajectory/predicted/<part>       LineStrips3D: predicted chunk of the wrists / fingertips
                                      (human hands) or end effectors (robots)
    trajectory/target/<part>          the same for the target chunk, when given
    action/predicted/<slot>           Scalars: first step of the predicted chunk, used slots only
    action/target/<slot>              Scalars: the executed / ground-truth action
    contacts                          Arrows3D: simulator contact points and forces
    metrics/<name>, metrics/success   Scalars: task metrics and success
    status                            TextLog: success / failure changes
    instruction                       TextDocument (logged when it changes)

Hands are posed by the hand model from the unified state (``human_mano`` embodiment, raw
units); for any other embodiment (robots, whose touch is already projected onto the unified MANO
surface) they are the flat rest hands of :meth:`TactileHands.rest`, palms up, as a tactile
display. Mesh triangles (and rest positions) are logged once, static; each step carries only
what changes. ``log_step(..., prefix="val/sample0")`` puts every path under a prefix (several
samples at one time).
"""

from __future__ import annotations

import logging
import os
import uuid
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from ttp_rl.keys import ACTION_DIM, HAND_NAMES, NUM_HANDS, NUM_TAXELS
from ttp_rl.spaces.action import ACTION_SLOTS
from ttp_rl.spaces.embodiments import get_embodiment
from ttp_rl.viz.arrays import as_array, check_shape, image_hwc
from ttp_rl.viz.hands import HAND_SLOTS, TactileHands
from ttp_rl.viz.heatmap import tactile_colors

__all__ = [
    "TIMELINE",
    "CAMERA_ROOT",
    "HANDS_MEASURED",
    "HANDS_PREDICTED",
    "TACTILE_CHUNK",
    "TACTILE_TARGET_CHUNK",
    "TRAJECTORY_PREDICTED",
    "TRAJECTORY_TARGET",
    "ACTION_PREDICTED",
    "ACTION_TARGET",
    "CONTACTS",
    "METRICS",
    "SUCCESS",
    "STATUS",
    "INSTRUCTION",
    "HUMAN_EMBODIMENT",
    "TIP_NAMES",
    "RerunLogger",
]

log = logging.getLogger(__name__)

TIMELINE = "step"
CAMERA_ROOT = "camera"
HANDS_MEASURED = "hands/measured"
HANDS_PREDICTED = "hands/predicted"
TACTILE_CHUNK = "tactile/predicted_chunk"
TACTILE_TARGET_CHUNK = "tactile/target_chunk"
TRAJECTORY_PREDICTED = "trajectory/predicted"
TRAJECTORY_TARGET = "trajectory/target"
ACTION_PREDICTED = "action/predicted"
ACTION_TARGET = "action/target"
CONTACTS = "contacts"
METRICS = "metrics"
SUCCESS = "metrics/success"
STATUS = "status"
INSTRUCTION = "instruction"
#: The embodiment whose unified vectors pose the hand model.
HUMAN_EMBODIMENT = "human_mano"
#: Keypoints drawn as trajectories (indices into the hand model's 21 keypoints).
TIP_NAMES: dict[str, int] = {"wrist": 0, "thumb": 16, "index": 17, "middle": 18, "ring": 19, "little": 20}
_EEF_SLOTS = {"right": "eef_position", "left": "left_eef_position"}


class RerunLogger:
    """One rerun recording of ttp_rl rollouts, predictions or dataset episodes.

    Keyword Args:
        path: write an ``.rrd`` file there (parent folders are created).
        spawn: spawn a local viewer and stream to it.
        connect_url: stream to a running viewer (e.g. ``"rerun+http://127.0.0.1:9876/proxy"``).
            Exactly one of ``path`` / ``spawn`` / ``connect_url``.
        application_id: rerun application id (the viewer groups recordings by it).
        recording_id: default: a fresh uuid, so two loggers never share a recording.
        hands: the hand meshes (default: a new :class:`TactileHands`, stand-in hand).
        chunk_index: which step of a predicted tactile chunk colours the predicted hands.
        prediction_offset: translation (m) of the predicted hands relative to the measured ones.
        force_scale: arrow length per newton of contact force (m / N).
        jpeg_quality: JPEG-compress camera images at this quality (1-100; needs Pillow);
            None logs them raw (lossless, about 3 bytes per pixel).

    Examples:
        >>> import torch
        >>> with RerunLogger(path="/tmp/ttp_example.rrd") as rlog:  # doctest: +SKIP
        ...     rlog.log_step(0, tactile=torch.rand(2, 351), instruction="pick up the cup")
    """

    def __init__(
        self,
        *,
        path: str | os.PathLike | None = None,
        spawn: bool = False,
        connect_url: str | None = None,
        application_id: str = "ttp_rl",
        recording_id: str | None = None,
        hands: TactileHands | None = None,
        chunk_index: int = 0,
        prediction_offset: tuple[float, float, float] = (0.0, 0.3, 0.0),
        force_scale: float = 0.01,
        jpeg_quality: int | None = None,
    ) -> None:
        import rerun as rr

        if sum((path is not None, bool(spawn), connect_url is not None)) != 1:
            raise ValueError(
                f"RerunLogger: give exactly one of path / spawn / connect_url, got {path=!r}, "
                f"{spawn=!r}, {connect_url=!r}"
            )
        self.rr = rr
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id or str(uuid.uuid4()))
        self.path = None if path is None else Path(path)
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(self.path)
        elif spawn:
            self.rec.spawn()
        else:
            self.rec.connect_grpc(connect_url)
        self.hands = hands if hands is not None else TactileHands()
        self.chunk_index = int(chunk_index)
        self.prediction_offset = np.asarray(prediction_offset, np.float32)
        self.force_scale = float(force_scale)
        if jpeg_quality is not None and not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in [1, 100] or None, got {jpeg_quality!r}")
        self.jpeg_quality = jpeg_quality
        self._static: set[str] = set()
        self._instruction: str | None = None
        self._success: bool | None = None
        self._rest = {s: v.numpy().astype(np.float32) for s, v in self.hands.rest().items()}
        sink = self.path or ("spawned viewer" if spawn else connect_url)
        log.debug("rerun recording %s -> %s", self.rec.get_recording_id(), sink)

    # -- lifecycle ------------------------------------------------------------------------------
    def close(self) -> None:
        """Flush and close the sink (the ``.rrd`` file is complete afterwards)."""
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> RerunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _static_once(self, entity: str, archetype: object) -> None:
        if entity not in self._static:
            self.rec.log(entity, archetype, static=True)
            self._static.add(entity)

    # -- pieces ---------------------------------------------------------------------------------
    def _mesh(self, entity: str, colors: np.ndarray, vertices: np.ndarray | None, rest: np.ndarray) -> None:
        """Log a hand mesh: posed ``vertices [778, 3]`` per step, or static rest positions."""
        Mesh3D = self.rr.Mesh3D
        mode = "posed" if vertices is not None else "rest"
        key = f"{entity}#{mode}"
        other = f"{entity}#{'rest' if mode == 'posed' else 'posed'}"
        if other in self._static:
            raise ValueError(
                f"entity {entity!r}: this recording already draws it {other.split('#')[1]}; a hand's "
                "pose source (state of a human_mano embodiment, or the rest display) is fixed per recording"
            )
        if key not in self._static:
            fields = {"triangle_indices": self.hands.faces}
            if vertices is None:
                fields["vertex_positions"] = rest
            self.rec.log(entity, Mesh3D.from_fields(**fields), static=True)
            self._static.add(key)
        if vertices is None:
            self.rec.log(entity, Mesh3D.from_fields(vertex_colors=colors))
        else:
            self.rec.log(entity, Mesh3D.from_fields(vertex_positions=vertices, vertex_colors=colors))

    def _hands(
        self,
        root: str,
        tactile: np.ndarray | torch.Tensor,
        available: np.ndarray | torch.Tensor | None,
        posed: dict[str, np.ndarray] | None,
        offset: np.ndarray,
        present: np.ndarray | None,
    ) -> None:
        t = torch.as_tensor(as_array(tactile, root))
        if t.shape != (NUM_HANDS, NUM_TAXELS):
            raise ValueError(f"{root}: tactile must be [{NUM_HANDS}, {NUM_TAXELS}] (hands {HAND_NAMES}), got {list(t.shape)}")
        av = None if available is None else torch.as_tensor(as_array(available, f"{root} available", np.bool_))
        colors = self.hands.colors(t, available=av)
        for side in HAND_NAMES:
            if posed is not None and present is not None and not present[ACTION_SLOTS[HAND_SLOTS[side][2]]].any():
                continue  # a posed hand the state does not describe is not drawn
            verts = None if posed is None else posed[side] + offset
            self._mesh(f"{root}/{side}", colors[side], verts, self._rest[side] + offset)

    def _slots(self, root: str, values: np.ndarray, used: np.ndarray) -> None:
        for name, s in ACTION_SLOTS.items():
            if used[s].any():
                entity = f"{root}/{name}"
                dims = range(s.start, s.stop)
                self._static_once(entity, self.rr.SeriesLines(names=[f"{name}[{i - s.start}]" for i in dims]))
                self.rec.log(entity, self.rr.Scalars(values[s].astype(np.float64)))

    def _trajectory(
        self, root: str, chunk: np.ndarray, used: np.ndarray, posed: dict[str, np.ndarray] | None
    ) -> None:
        """Predicted / target chunk ``[K, 200]`` as 3D polylines."""
        if posed is not None:  # human hands: wrist and fingertip keypoints [K, 21, 3]
            for side in HAND_NAMES:
                if not used[ACTION_SLOTS[HAND_SLOTS[side][2]]].any():
                    continue  # this hand's articulation is not part of the action
                kp = posed[side]
                strips = [kp[:, j, :] for j in TIP_NAMES.values()]  # 6 x [K, 3]
                self.rec.log(f"{root}/{side}", self.rr.LineStrips3D(strips, labels=list(TIP_NAMES)))
            return
        for side, name in _EEF_SLOTS.items():
            s = ACTION_SLOTS[name]
            if used[s].all():
                self.rec.log(f"{root}/{side}_eef", self.rr.LineStrips3D([chunk[:, s]]))

    def _used(self, mask: object | None, embodiment: str | None, *values: np.ndarray) -> np.ndarray:
        if mask is not None:
            m = as_array(mask, "action_mask", np.bool_)
            check_shape(m, "action_mask", (ACTION_DIM,), f"[{ACTION_DIM}]")
            return m
        if embodiment is not None:
            return get_embodiment(embodiment).action_mask().numpy()
        used = np.zeros(ACTION_DIM, bool)
        for v in values:
            used |= (v.reshape(-1, ACTION_DIM) != 0).any(0)
        return used

    # -- one step -------------------------------------------------------------------------------
    def log_step(
        self,
        step: int,
        *,
        images: Mapping[str, object] | object | None = None,
        tactile: object | None = None,
        tactile_available: object | None = None,
        state: object | None = None,
        state_mask: object | None = None,
        action: object | None = None,
        action_mask: object | None = None,
        pred_action: object | None = None,
        pred_tactile: object | None = None,
        target_action_chunk: object | None = None,
        contact_points: object | None = None,
        contact_forces: object | None = None,
        metrics: Mapping[str, object] | None = None,
        success: object | None = None,
        instruction: str | None = None,
        embodiment: str | None = None,
        target_tactile: object | None = None,
        prefix: str = "",
    ) -> None:
        """Log one control step (``step`` on the :data:`TIMELINE` timeline). All optional.

        Args:
            step: control step index.

        Keyword Args:
            images: ``{camera: [H, W, 3] or [3, H, W]}``, or a stack ``[V, 3, H, W]`` /
                ``[V, H, W, 3]`` (views named ``view0``, ``view1``, ...). uint8, or float in [0, 1].
            tactile: measured touch ``[hands, 351]`` in [0, 1] (hands ordered left, right).
            tactile_available: bool ``[hands]``; False hands are drawn grey ("no data").
            state: unified state ``[200]``, raw units (poses human hands; shapes predicted ones).
            state_mask: bool ``[200]``, the state dims the embodiment uses; a human hand whose
                theta slot is unused (e.g. the absent left hand of single-hand data) is not drawn.
            action: the executed / ground-truth action ``[200]``, logged as slot scalars.
            action_mask: bool ``[200]``, the dims to plot (default: the embodiment's action mask,
                else the dims that are non-zero in the given actions).
            pred_action: predicted action chunk ``[K, 200]``, raw units.
            pred_tactile: predicted tactile chunk ``[K, hands, 351]`` in [0, 1].
            target_action_chunk: ground-truth chunk ``[K, 200]`` (trajectory beside the prediction).
            contact_points / contact_forces: ``[P, 3]`` world points (m) and forces (N).
            metrics: ``{name: scalar}`` task metrics.
            success: bool scalar.
            instruction: the language instruction (logged when it changes).
            embodiment: registry name; ``"human_mano"`` poses the hand model from ``state`` /
                ``pred_action``, anything else (or None) uses the rest-hand display.
            target_tactile: ground-truth tactile chunk ``[K, hands, 351]`` (an image beside the
                predicted one).
            prefix: entity-path prefix (e.g. ``"val/sample0"``).
        """
        def at(entity: str) -> str:
            return f"{prefix.strip('/')}/{entity}" if prefix else entity

        rr, rec = self.rr, self.rec
        rec.set_time(TIMELINE, sequence=int(step))
        human = embodiment == HUMAN_EMBODIMENT
        if instruction is not None and instruction != self._instruction:
            rec.log(at(INSTRUCTION), rr.TextDocument(str(instruction)))
            self._instruction = instruction
        if images is not None:
            if not isinstance(images, Mapping):
                stack = images.detach().cpu().numpy() if isinstance(images, torch.Tensor) else np.asarray(images)
                if stack.ndim != 4:
                    raise ValueError(f"images: expected a stack [V, 3, H, W] or a mapping, got {list(stack.shape)}")
                images = {f"view{v}": stack[v] for v in range(stack.shape[0])}
            for name, img in images.items():
                image = rr.Image(image_hwc(img, name))
                if self.jpeg_quality is not None:
                    image = image.compress(jpeg_quality=int(self.jpeg_quality))
                rec.log(at(f"{CAMERA_ROOT}/{name}"), image)

        state_np = None if state is None else as_array(state, "state")
        if state_np is not None:
            check_shape(state_np, "state", (ACTION_DIM,), f"[{ACTION_DIM}]")
        zero = np.zeros(3, np.float32)
        present = None
        if state_mask is not None:
            present = as_array(state_mask, "state_mask", np.bool_)
            check_shape(present, "state_mask", (ACTION_DIM,), f"[{ACTION_DIM}]")
        if tactile is not None:
            posed = None
            if human and state_np is not None:
                out = self.hands.pose(torch.from_numpy(state_np))
                posed = {s: v.numpy() for s, (v, _) in out.items()}
            self._hands(at(HANDS_MEASURED), tactile, tactile_available, posed, zero, present)

        arrays = {}
        for name, value, shape, text in (
            ("action", action, (ACTION_DIM,), f"[{ACTION_DIM}]"),
            ("pred_action", pred_action, (None, ACTION_DIM), f"[K, {ACTION_DIM}]"),
            ("target_action_chunk", target_action_chunk, (None, ACTION_DIM), f"[K, {ACTION_DIM}]"),
        ):
            if value is not None:
                arrays[name] = as_array(value, name)
                check_shape(arrays[name], name, shape, text)
        used = self._used(action_mask, embodiment, *arrays.values()) if arrays else None
        if "action" in arrays:
            self._slots(at(ACTION_TARGET), arrays["action"], used)
        chunk_poses: dict[str, dict[str, np.ndarray]] = {}
        for name, root in (("pred_action", TRAJECTORY_PREDICTED), ("target_action_chunk", TRAJECTORY_TARGET)):
            if name not in arrays:
                continue
            chunk = arrays[name]
            posed = None
            if human:
                shape_src = None if state_np is None else torch.from_numpy(state_np)
                out = self.hands.pose(torch.from_numpy(chunk), state=shape_src)
                posed = {s: k.numpy() for s, (_, k) in out.items()}
                chunk_poses[name] = {s: v.numpy() for s, (v, _) in out.items()}
            self._trajectory(at(root), chunk, used, posed)
        if "pred_action" in arrays:
            self._slots(at(ACTION_PREDICTED), arrays["pred_action"][0], used)

        if pred_tactile is not None:
            pt = as_array(pred_tactile, "pred_tactile")
            check_shape(pt, "pred_tactile", (None, NUM_HANDS, NUM_TAXELS), f"[K, {NUM_HANDS}, {NUM_TAXELS}]")
            k = self.chunk_index
            if not 0 <= k < pt.shape[0]:
                raise ValueError(f"chunk_index {k} is outside the predicted chunk of length {pt.shape[0]}")
            posed = None
            if "pred_action" in chunk_poses:
                posed = {s: v[min(k, v.shape[0] - 1)] for s, v in chunk_poses["pred_action"].items()}
            elif human and state_np is not None:
                out = self.hands.pose(torch.from_numpy(state_np))
                posed = {s: v.numpy() for s, (v, _) in out.items()}
            self._hands(at(HANDS_PREDICTED), pt[k], tactile_available, posed, self.prediction_offset, present)
        for name, value, root in (
            ("pred_tactile", pred_tactile, TACTILE_CHUNK),
            ("target_tactile", target_tactile, TACTILE_TARGET_CHUNK),
        ):
            if value is None:
                continue
            chunk = as_array(value, name)
            check_shape(chunk, name, (None, NUM_HANDS, NUM_TAXELS), f"[K, {NUM_HANDS}, {NUM_TAXELS}]")
            for h, side in enumerate(HAND_NAMES):
                img = tactile_colors(chunk[:, h, :], cmap=self.hands.cmap, name=f"{name}[{side}]")
                rec.log(at(f"{root}/{side}"), rr.Image(img))  # [K, 351, 3]

        if contact_points is not None or contact_forces is not None:
            if contact_points is None or contact_forces is None:
                raise ValueError("contact_points and contact_forces go together; got only one")
            p, f = as_array(contact_points, "contact_points"), as_array(contact_forces, "contact_forces")
            check_shape(p, "contact_points", (None, 3), "[P, 3]")
            if f.shape != p.shape:
                raise ValueError(f"contact_forces: expected shape {list(p.shape)} like contact_points, got {list(f.shape)}")
            rec.log(at(CONTACTS), rr.Arrows3D(origins=p, vectors=f * self.force_scale))
        for name, value in (metrics or {}).items():
            v = as_array(value, f"metric {name!r}", np.float64).reshape(-1)  # vectors: one series each
            if v.size == 0:
                raise ValueError(f"metric {name!r}: empty value")
            rec.log(at(f"{METRICS}/{name}"), rr.Scalars(v))
        if success is not None:
            ok = bool(as_array(success, "success", np.bool_).reshape(-1)[0])
            rec.log(at(SUCCESS), rr.Scalars(float(ok)))
            if ok != self._success:
                rec.log(at(STATUS), rr.TextLog("success" if ok else "not (yet) successful",
                                           level="INFO" if ok else "WARN"))
                self._success = ok
