"""The two hand meshes the viewers draw: posed by the hand model, coloured by touch.

:class:`TactileHands` bundles, per side (:data:`ttp_rl.keys.HAND_NAMES` order: left, right), the
hand model, its taxel layout and the :class:`~ttp_rl.viz.heatmap.TaxelInterpolator`, built once.

- :meth:`TactileHands.pose`: unified 200-dim vectors of the ``human_mano`` embodiment
  ``[*B, 200]`` -> posed meshes ``[*B, 778, 3]`` and keypoints ``[*B, 21, 3]`` per side, reading the
  slots ``eef_position`` / ``eef_rotation`` / ``right_theta`` / ``right_beta`` (``left_*`` for the
  left hand), as :func:`ttp_rl.eval.pretrain.decode_human_hands` does. Betas are state-only
  slots, so they come from a separate ``state`` when posing an action.
- :meth:`TactileHands.rest`: the flat rest hands placed side by side (a "tactile display") for
  embodiments whose touch lives on the unified MANO surface but whose body is not a human hand
  (robots in simulation).
- :meth:`TactileHands.colors`: unified touch ``[*B, hands, 351]`` -> vertex colours
  ``[*B, 778, 3]`` per side; a hand without a sensor (``available`` False) is grey, never "no
  contact".
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ttp_rl.hand import load_hand_params
from ttp_rl.hand.model import HandModel
from ttp_rl.keys import ACTION_DIM, HAND_NAMES, NUM_HANDS, NUM_TAXELS
from ttp_rl.spaces.action import slot
from ttp_rl.spaces.tactile import check_tensor
from ttp_rl.spaces.taxels import load_taxel_layout
from ttp_rl.viz.heatmap import NO_DATA_COLOR, TaxelInterpolator, tactile_colors

__all__ = ["HAND_SLOTS", "TactileHands"]

#: side -> (position, rotation, theta, beta) slot names of the unified space.
HAND_SLOTS: dict[str, tuple[str, str, str, str]] = {
    "right": ("eef_position", "eef_rotation", "right_theta", "right_beta"),
    "left": ("left_eef_position", "left_eef_rotation", "left_theta", "left_beta"),
}


class TactileHands:
    """Both hands' models, layouts and interpolators (see the module docstring).

    Keyword Args:
        mano_dir: folder with MANO files (default: ttp_rl's stand-in hand). The taxel layout must
            be built on the same mesh (``layout_directory``).
        layout_version / layout_directory: which taxel layout (default: the shipped v1).
        cmap: the colour map (:data:`ttp_rl.viz.heatmap.COLORMAPS`).
        radius: interpolation reach onto uncovered vertices (m), see
            :meth:`TaxelInterpolator.from_layout`.
        display_gap: distance (m) between the two rest hands of :meth:`rest`.
        flat_hand_mean: the pose convention of the theta slots (MANO's default ``False``: a zero
            theta is the relaxed mean hand; the convention ttp_rl's datasets are written in).

    Examples:
        >>> import torch
        >>> hands = TactileHands()
        >>> verts = hands.rest()                      # {"left": [778, 3], "right": [778, 3]}
        >>> cols = hands.colors(torch.zeros(2, 351))  # {"left": uint8 [778, 3], ...}
        >>> hands.faces.shape
        (1538, 3)
    """

    def __init__(
        self,
        *,
        mano_dir: str | Path | None = None,
        layout_version: str = "v1",
        layout_directory: str | Path | None = None,
        cmap: str = "inferno",
        radius: float = 0.008,
        display_gap: float = 0.05,
        flat_hand_mean: bool = False,
    ) -> None:
        self.cmap = cmap
        self.models: dict[str, HandModel] = {}
        self.interpolators: dict[str, TaxelInterpolator] = {}
        self._rest: dict[str, torch.Tensor] = {}
        faces = None
        for side in HAND_NAMES:
            params = load_hand_params(side, mano_dir)
            layout = load_taxel_layout(layout_version, side=side, directory=layout_directory)
            if layout.hand_name != params.name:
                raise ValueError(
                    f"taxel layout {layout_version!r} ({side}) was built on hand "
                    f"{layout.hand_name!r}, but the hand model is {params.name!r}; build a layout "
                    "for this hand (ttp_rl.spaces.taxel_build.layout_for_hand)"
                )
            model = HandModel(params, flat_hand_mean=flat_hand_mean)
            self.models[side] = model
            self.interpolators[side] = TaxelInterpolator.from_layout(
                layout, rest_vertices=params.v_template, radius=radius
            )
            self._rest[side] = params.v_template.float()
            faces = params.faces if faces is None else faces
        #: int32 triangles ``[1538, 3]`` (both hands share MANO's topology).
        self.faces: np.ndarray = faces.numpy().astype(np.int32)
        self.display_gap = display_gap

    # -- geometry -------------------------------------------------------------------------------
    @torch.no_grad()
    def pose(
        self, unified: torch.Tensor, *, state: torch.Tensor | None = None
    ) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """Pose both hands from unified ``human_mano`` vectors.

        Args:
            unified: float ``[*B, 200]`` (a state, or an action chunk ``[*B, K, 200]``).

        Keyword Args:
            state: float ``[*S, 200]`` whose beta slots shape the hands, with ``*S`` a prefix of
                ``*B`` (default: ``unified`` itself). Unnormalised (raw) units.

        Returns:
            ``{side: (vertices [*B, 778, 3], keypoints [*B, 21, 3])}``.
        """
        check_tensor("unified", unified, (ACTION_DIM,), expected=f"[*B, {ACTION_DIM}]")
        unified = unified.float()
        state = unified if state is None else state.float()
        check_tensor("state", state, (ACTION_DIM,), expected=f"[*S, {ACTION_DIM}]")
        if state.shape[:-1] != unified.shape[: state.ndim - 1]:
            raise ValueError(
                f"state batch shape {list(state.shape[:-1])} is not a prefix of the unified "
                f"batch shape {list(unified.shape[:-1])}"
            )
        out = {}
        for side in HAND_NAMES:
            pos, rot, theta, beta = HAND_SLOTS[side]
            betas = state[..., slot(beta)]  # [*S, 10]
            extra = unified.ndim - state.ndim
            betas = betas.reshape(*betas.shape[:-1], *([1] * extra), 10)  # [*S, 1.., 10]
            betas = betas.expand(*unified.shape[:-1], 10)  # [*B, 10]
            posed = self.models[side](
                betas=betas,
                hand_pose=unified[..., slot(theta)],
                global_orient=unified[..., slot(rot)],
                transl=unified[..., slot(pos)],
            )
            out[side] = (posed.vertices, posed.joints)
        return out

    def rest(self) -> dict[str, torch.Tensor]:
        """The flat rest hands, palms up, side by side: ``{side: vertices [778, 3]}``.

        The left hand sits at negative x, the right at positive x, ``display_gap`` apart, fingers
        pointing outwards; both are rotated by +90 degrees about x, which turns the rest hand's
        volar side (+y on the MANO-interface rest mesh) to +z: a viewer looking down -z sees the
        palms and their taxels.
        """
        out = {}
        rot = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # +90 deg about x
        for side in HAND_NAMES:
            v = self._rest[side] @ rot.T  # [778, 3]
            centre = v.mean(0)
            sign = -1.0 if side == "left" else 1.0
            half = (v[:, 0].max() - v[:, 0].min()) / 2
            shift = torch.tensor([sign * (half + self.display_gap / 2), 0.0, 0.0]) - centre
            out[side] = v + shift
        return out

    # -- colours --------------------------------------------------------------------------------
    @torch.no_grad()
    def vertex_values(self, tactile: torch.Tensor) -> dict[str, torch.Tensor]:
        """Unified touch ``[*B, hands, 351]`` (or one hand ``[*B, 351]`` for both) -> ``{side: [*B, 778]}``."""
        if tactile.shape[-1:] != (NUM_TAXELS,):
            raise ValueError(f"tactile: expected [*B, {NUM_HANDS}, {NUM_TAXELS}], got {list(tactile.shape)}")
        check_tensor("tactile", tactile, (NUM_TAXELS,), expected=f"[*B, {NUM_HANDS}, {NUM_TAXELS}]")
        tactile = tactile.float()
        out = {}
        for h, side in enumerate(HAND_NAMES):
            t = tactile if tactile.ndim == 1 else tactile[..., h, :]  # [*B, 351]
            if tactile.ndim >= 2 and tactile.shape[-2] != NUM_HANDS:
                raise ValueError(
                    f"tactile: expected [*B, {NUM_HANDS}, {NUM_TAXELS}] (hands {HAND_NAMES}), got "
                    f"{list(tactile.shape)}"
                )
            out[side] = self.interpolators[side](t)
        return out

    def colors(
        self,
        tactile: torch.Tensor,
        *,
        available: torch.Tensor | None = None,
        vmin: float | None = None,
        vmax: float | None = None,
    ) -> dict[str, np.ndarray]:
        """Vertex colours of both hands: ``{side: uint8 [*B, 778, 3]}``.

        Args:
            tactile: float ``[*B, hands, 351]`` in [0, 1] (or with ``vmin``/``vmax``).

        Keyword Args:
            available: bool ``[*B, hands]``; a hand without a sensor is drawn in
                :data:`~ttp_rl.viz.heatmap.NO_DATA_COLOR`.
            vmin / vmax: explicit normalisation (see :func:`tactile_colors`).
        """
        if tactile.ndim < 2:
            raise ValueError(f"tactile: expected [*B, {NUM_HANDS}, {NUM_TAXELS}], got {list(tactile.shape)}")
        values = self.vertex_values(tactile)
        if available is not None and available.shape != tactile.shape[:-1]:
            raise ValueError(
                f"available: expected shape {list(tactile.shape[:-1])} ([*B, hands]), got "
                f"{list(available.shape)}"
            )
        out = {}
        for h, side in enumerate(HAND_NAMES):
            cols = tactile_colors(
                values[side], cmap=self.cmap, vmin=vmin, vmax=vmax, name=f"tactile[{side}]"
            )
            if available is not None:
                missing = ~available[..., h].cpu().numpy().astype(bool)  # [*B]
                cols[missing] = NO_DATA_COLOR
            out[side] = cols
        return out
