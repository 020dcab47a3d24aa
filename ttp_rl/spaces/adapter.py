"""The embodiment adapter: how a robot's (or a human's) NATIVE state/action vector maps into the
200-dim unified space of :mod:`ttp_rl.spaces.action`.

An :class:`Embodiment` is an ordered tuple of :class:`FieldMap` s. The native vector is the
concatenation of the fields, in order; each field lands on one slot of
:data:`~ttp_rl.spaces.action.ACTION_SLOTS` (optionally on a sub-range of it, via ``offset``).
Unified dims no field uses are exactly zero, and :meth:`Embodiment.state_mask` /
:meth:`Embodiment.action_mask` say which dims are real.

The one exception to "slots only": the paper's table reserves the 6 dims after
``dexhand_position`` (26-31, "Right hand extension") and after ``left_dexhand_position``
(38-43, "Left hand extension") without naming them. A field on a dexterous-hand slot may run past
the slot's end into that extension (e.g. the 12-DoF DexBotic hand: 6 dims in ``dexhand_position``
and 6 in 26-31). The extension is derived from the slot table (:data:`HAND_EXTENSION_DIMS`);
:data:`~ttp_rl.spaces.action.ACTION_SLOTS` is not changed.

The registry of platforms is :mod:`ttp_rl.spaces.embodiments`.

Examples:
    >>> import torch
    >>> emb = Embodiment(
    ...     name="toy", native_dim=4, hands=("right",), tactile_hands=(), tactile_sensor="none",
    ...     fields=(FieldMap("pos", "eef_position", ("x", "y", "z")),
    ...             FieldMap("grip", "gripper_position", ("grip",))))
    >>> u = emb.to_unified(torch.randn(5, 4))  # [5, 200]
    >>> bool((u[:, ~emb.state_mask()] == 0).all()), emb.from_unified(u).shape
    (True, torch.Size([5, 4]))
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from ttp_rl.keys import ACTION_DIM, HAND_NAMES
from ttp_rl.spaces.action import ACTION_SLOTS, STATE_ONLY_SLOTS, reserved_dims, slot

__all__ = ["TACTILE_SENSORS", "HAND_EXTENSION_DIMS", "FieldMap", "Embodiment"]

#: Tactile sensor kinds (consumed by the tactile projectors of :mod:`ttp_rl.spaces`).
TACTILE_SENSORS: tuple[str, ...] = (
    "mano_surface",  # human tactile glove, already on the MANO surface (HOI-Tac / DeskTask-Tac)
    "inspire_piezo",  # Inspire RH56 piezoresistive arrays on fingers and palm
    "gripper_gel_pad",  # DM-Tac visuo-tactile gel pads on a parallel gripper
    "fingertip_3axis",  # DexBotic 3-axis fingertip sensors
    "cell_grid",  # any array of pressure cells: named grids on hand regions (an embodiment file)
    "none",
)


def _extension(slot_name: str) -> int:
    """Number of reserved dims directly after ``slot_name`` (its paper "hand extension")."""
    reserved = set(reserved_dims())
    stop = slot(slot_name).stop
    n = 0
    while stop + n in reserved:
        n += 1
    return n


#: Dexterous-hand slot -> how many reserved dims after it a field may extend into (the paper's
#: "Right hand extension" 26-31 and "Left hand extension" 38-43).
HAND_EXTENSION_DIMS: dict[str, int] = {
    name: _extension(name) for name in ("dexhand_position", "left_dexhand_position")
}


@dataclass(frozen=True)
class FieldMap:
    """One native field and where it lands in the unified space.

    Args:
        field: the native field's name (e.g. ``"arm_joints"``).
        slot: the unified slot it lands on (a name of :data:`ACTION_SLOTS`).
        names: the per-dim native names (e.g. ``"panda_joint1"``); the field's size is ``len(names)``.
        offset: first dim inside the slot (a sub-range), 0 by default. The field must fit in the
            slot, except on a dexterous-hand slot where it may extend into the hand extension
            (:data:`HAND_EXTENSION_DIMS`).
    """

    field: str
    slot: str
    names: tuple[str, ...]
    offset: int = 0

    @property
    def size(self) -> int:
        return len(self.names)

    def unified_range(self) -> range:
        """The unified dims of this field, in native order."""
        s = slot(self.slot)
        room = (s.stop - s.start) + HAND_EXTENSION_DIMS.get(self.slot, 0)
        if self.offset < 0 or self.size == 0 or self.offset + self.size > room:
            raise ValueError(
                f"field {self.field!r}: offset {self.offset!r} + size {self.size!r} does not fit "
                f"slot {self.slot!r} ({s.stop - s.start} dims"
                f"{f' + {room - (s.stop - s.start)} extension dims' if room > s.stop - s.start else ''})"
            )
        return range(s.start + self.offset, s.start + self.offset + self.size)


@dataclass(frozen=True)
class Embodiment:
    """A platform's native vector layout and its map into the unified 200-dim space.

    Args:
        name: registry name.
        native_dim: length of the native vector (checked against the fields).
        fields: ordered field maps; the native vector is their concatenation.
        hands: which hands exist (a subset of :data:`~ttp_rl.keys.HAND_NAMES`); a single arm is
            the right one (its slots are ``eef_*``, ``arm_joint_position``, ...).
        tactile_hands: which hands carry tactile sensors (a subset of ``hands``).
        tactile_sensor: the sensor kind (one of :data:`TACTILE_SENSORS`).
        description: free text (the platform and the native layout).
        tactile_options: keyword arguments of the sensor's projector
            (:func:`ttp_rl.spaces.tactile_robot.embodiment_projector`), e.g. a ``cell_grid``
            sensor's ``grids``; JSON-able.

    Vectors are batched: ``native [*B, native_dim]`` <-> ``unified [*B, 200]``; the float dtype
    and device are preserved.
    """

    name: str
    native_dim: int
    fields: tuple[FieldMap, ...]
    hands: tuple[str, ...]
    tactile_hands: tuple[str, ...]
    tactile_sensor: str
    description: str = ""
    tactile_options: dict = field(default_factory=dict, hash=False)
    _index: torch.Tensor = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = f"embodiment {self.name!r}"
        for name in ("fields", "hands", "tactile_hands"):  # lists -> tuples (hashable, immutable)
            object.__setattr__(self, name, tuple(getattr(self, name)))
        total = sum(f.size for f in self.fields)
        if total != self.native_dim:
            raise ValueError(
                f"{where}: fields sum to {total} dims, native_dim is {self.native_dim!r}"
            )
        for f in self.fields:
            if f.slot not in ACTION_SLOTS:
                slot(f.slot)  # raises the KeyError listing the known slots
        index = [i for f in self.fields for i in f.unified_range()]
        if len(set(index)) != len(index):
            dup = sorted({i for i in index if index.count(i) > 1})
            raise ValueError(f"{where}: fields overlap on unified dims {dup}")
        names = [n for f in self.fields for n in f.names]
        if len(set(names)) != len(names):
            raise ValueError(
                f"{where}: duplicate native names {sorted({n for n in names if names.count(n) > 1})}"
            )
        for label, hs, allowed in (
            ("hands", self.hands, HAND_NAMES),
            ("tactile_hands", self.tactile_hands, self.hands),
        ):
            bad = [h for h in hs if h not in allowed]
            if bad or len(set(hs)) != len(hs):
                raise ValueError(f"{where}: {label} {hs!r} must be distinct names from {allowed!r}")
        if self.tactile_sensor not in TACTILE_SENSORS:
            raise ValueError(
                f"{where}: unknown tactile_sensor {self.tactile_sensor!r}; known: {TACTILE_SENSORS}"
            )
        if (self.tactile_sensor == "none") != (len(self.tactile_hands) == 0):
            raise ValueError(
                f"{where}: tactile_sensor {self.tactile_sensor!r} disagrees with tactile_hands "
                f"{self.tactile_hands!r}"
            )
        object.__setattr__(self, "_index", torch.tensor(index, dtype=torch.long))

    # -- layout ---------------------------------------------------------------------------
    @property
    def native_names(self) -> tuple[str, ...]:
        """Per-dim native names, ``len == native_dim``."""
        return tuple(n for f in self.fields for n in f.names)

    @property
    def num_hands(self) -> int:
        return len(self.hands)

    def unified_index(self) -> torch.Tensor:
        """long ``[native_dim]``: the unified dim of each native dim."""
        return self._index.clone()

    def field_slice(self, name: str) -> slice:
        """The native slice of field ``name`` (``KeyError`` listing the fields if unknown)."""
        start = 0
        for f in self.fields:
            if f.field == name:
                return slice(start, start + f.size)
            start += f.size
        raise KeyError(
            f"embodiment {self.name!r} has no field {name!r}; fields: "
            f"{', '.join(f.field for f in self.fields)}"
        )

    def state_mask(self, device: torch.device | str | None = None) -> torch.Tensor:
        """bool ``[200]``: True on every unified dim the native vector fills."""
        mask = torch.zeros(ACTION_DIM, dtype=torch.bool, device=device)
        mask[self._index.to(mask.device)] = True
        return mask

    def action_mask(self, device: torch.device | str | None = None) -> torch.Tensor:
        """bool ``[200]``: :meth:`state_mask` without the state-only slots (``*_beta``)."""
        mask = self.state_mask(device)
        for name in STATE_ONLY_SLOTS:
            mask[slot(name)] = False
        return mask

    def tactile_available(self, device: torch.device | str | None = None) -> torch.Tensor:
        """bool ``[hands]`` in :data:`~ttp_rl.keys.HAND_NAMES` order: True where a sensor is."""
        return torch.tensor([h in self.tactile_hands for h in HAND_NAMES], device=device)

    # -- conversion -----------------------------------------------------------------------
    def _check(self, x: torch.Tensor, dim: int, what: str) -> None:
        if not isinstance(x, torch.Tensor):
            raise TypeError(
                f"embodiment {self.name!r}: {what} must be a torch.Tensor, got {type(x).__name__}"
            )
        if x.ndim == 0 or x.shape[-1] != dim:
            raise ValueError(
                f"embodiment {self.name!r}: {what} must have shape [*B, {dim}], got {list(x.shape)}"
            )
        if not x.is_floating_point():
            raise ValueError(
                f"embodiment {self.name!r}: {what} must be a float tensor, got dtype {x.dtype}"
            )
        finite = torch.isfinite(x)
        if not bool(finite.all()):
            idx = tuple(int(i) for i in (~finite).nonzero()[0])
            name = self.native_names[idx[-1]] if what == "native" else f"unified dim {idx[-1]}"
            raise ValueError(
                f"embodiment {self.name!r}: {what} has a non-finite value {float(x[idx])!r} at "
                f"index {idx} ({name})"
            )

    def to_unified(self, native: torch.Tensor, *, validate: bool = True) -> torch.Tensor:
        """Place ``native [*B, native_dim]`` into the unified space ``[*B, 200]``.

        Unused unified dims are exactly zero. ``validate`` checks shape, dtype and finiteness
        (raising ``ValueError`` that names the embodiment, the expected shape and the offending
        index/value); it reads the data, so pass ``False`` for sync-free use on an accelerator.
        """
        if validate:
            self._check(native, self.native_dim, "native")
        out = native.new_zeros(*native.shape[:-1], ACTION_DIM)  # [*B, 200]
        return out.index_copy(-1, self._index.to(native.device), native)

    def from_unified(
        self, unified: torch.Tensor, *, strict: bool = True, validate: bool = True
    ) -> torch.Tensor:
        """Read the native vector ``[*B, native_dim]`` back from ``unified [*B, 200]``.

        Keyword Args:
            strict: non-zero values on unified dims this embodiment does not use raise a
                ``ValueError`` naming those dims (nothing is silently dropped). ``strict=False``
                ignores them (e.g. a policy's raw output, whose unused dims are noise).
            validate: check shape, dtype and finiteness as in :meth:`to_unified`.
        """
        if validate:
            self._check(unified, ACTION_DIM, "unified")
        unused = ~self.state_mask(unified.device)
        if strict and bool(unused.any()):
            stray = (unified[..., unused] != 0).reshape(-1, int(unused.sum())).any(0)
            if bool(stray.any()):
                dims = torch.arange(ACTION_DIM)[unused.cpu()][stray.cpu()].tolist()
                raise ValueError(
                    f"embodiment {self.name!r}: unified vector has non-zero values on dims {dims} "
                    f"that this embodiment does not use; pass strict=False to ignore them"
                )
        return unified.index_select(-1, self._index.to(unified.device))  # [*B, native_dim]
