"""The unified spaces: action/state slots, embodiment adapters, the normaliser."""

from ttp_rl.spaces.action import ACTION_DIM, ACTION_SLOTS, STATE_ONLY_SLOTS, reserved_dims, slot
from ttp_rl.spaces.adapter import HAND_EXTENSION_DIMS, TACTILE_SENSORS, Embodiment, FieldMap
from ttp_rl.spaces.embodiments import (
    EMBODIMENTS,
    INSPIRE_DOF_NAMES,
    MANO_JOINT_NAMES,
    embodiment_id,
    embodiment_name,
    get_embodiment,
    mask_table,
    register_embodiment,
)
from ttp_rl.spaces.normalizer import NORMALIZER_MODES, Normalizer

__all__ = [
    "ACTION_DIM",
    "ACTION_SLOTS",
    "STATE_ONLY_SLOTS",
    "reserved_dims",
    "slot",
    "HAND_EXTENSION_DIMS",
    "TACTILE_SENSORS",
    "Embodiment",
    "FieldMap",
    "EMBODIMENTS",
    "INSPIRE_DOF_NAMES",
    "MANO_JOINT_NAMES",
    "embodiment_id",
    "embodiment_name",
    "get_embodiment",
    "mask_table",
    "register_embodiment",
    "NORMALIZER_MODES",
    "Normalizer",
]

# -- unified tactile space: taxel layout, projectors, proxy, strided history --------------------
from ttp_rl.spaces.history import history_indices, strided_history
from ttp_rl.spaces.tactile import (
    mesh_vertex_areas,
    mesh_vertex_normals,
    patch_vertex_forces,
    patches_to_taxels,
    taxels_to_vertices,
    vertices_to_taxels,
)
from ttp_rl.spaces.tactile_proxy import PROXY_HAND, tactile_proxy, tactile_proxy_hands
from ttp_rl.spaces.tactile_robot import (
    INSPIRE_GRIDS,
    INSPIRE_NUM_CELLS,
    TACTILE_PROJECTORS,
    FingertipForceProjector,
    GripperPadProjector,
    InspirePiezoProjector,
    MANOSurfaceProjector,
    NoTactileSensor,
    make_tactile_projector,
)
from ttp_rl.spaces.taxel_build import build_taxel_layout
from ttp_rl.spaces.taxels import (
    REGION_BUDGET,
    REGION_NAMES,
    TaxelLayout,
    group_uv,
    load_taxel_layout,
)

__all__ += [
    "history_indices",
    "strided_history",
    "mesh_vertex_areas",
    "mesh_vertex_normals",
    "patch_vertex_forces",
    "patches_to_taxels",
    "taxels_to_vertices",
    "vertices_to_taxels",
    "PROXY_HAND",
    "tactile_proxy",
    "tactile_proxy_hands",
    "INSPIRE_GRIDS",
    "INSPIRE_NUM_CELLS",
    "TACTILE_PROJECTORS",
    "FingertipForceProjector",
    "GripperPadProjector",
    "InspirePiezoProjector",
    "MANOSurfaceProjector",
    "NoTactileSensor",
    "make_tactile_projector",
    "build_taxel_layout",
    "REGION_BUDGET",
    "REGION_NAMES",
    "TaxelLayout",
    "group_uv",
    "load_taxel_layout",
]
