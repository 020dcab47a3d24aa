"""Embodiments described in YAML: a robot of your own without editing the library.

The built-in platforms are written this way too (``ttp_rl/assets/embodiments/*.yaml``). A file
describes the native state / action vector field by field, in order, and where each field lands
in the unified 200-dim space (a slot of :data:`~ttp_rl.spaces.action.ACTION_SLOTS`, optionally a
sub-range of it), which hands exist, and the tactile sensor with its projector's options::

    format: ttp_rl-embodiment-v1
    name: ur5e_inspire
    description: UR5e arm + Inspire hand with its own cell grids
    hands: [right]
    fields:                                   # the native vector, in this order
      - {field: arm_joints, slot: arm_joint_position,
         names: [shoulder_pan, shoulder_lift, elbow, wrist_1, wrist_2, wrist_3]}
      - {field: eef_position, slot: eef_position, names: {prefix: eef_pos_, count: 3}}
      - {field: eef_rotation, slot: eef_rotation, names: [rx, ry, rz]}   # axis-angle
      - {field: hand, slot: dexhand_position, names: [little, ring, middle, index,
                                                      thumb_bend, thumb_rotate]}
    tactile:                                  # absent: no touch
      sensor: cell_grid                       # a kind of ttp_rl.spaces.tactile_robot
      hands: [right]
      options:                                # the projector's keyword arguments
        full_scale: 1023
        grids:                                # name: rows, cols, MANO hand regions it covers
          index_tip: {rows: 4, cols: 4, regions: [index_tip]}
          palm: {rows: 8, cols: 8, regions: [palm_thenar, palm_hypothenar, palm_distal]}

``names`` is a list, or ``{prefix: p, count: n}`` for ``p0 .. p{n-1}``. A field's size is its
number of names; ``offset`` (default 0) is its first dim inside the slot. Every error names the
file and the field (``fields[2].slot``) and says what was expected.

>>> emb = load_embodiment("my_robot.yaml")         # doctest: +SKIP  (registered, next id)
>>> emb = get_embodiment("my_robot.yaml")          # doctest: +SKIP  (the same, by path)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ttp_rl.spaces.adapter import TACTILE_SENSORS, Embodiment, FieldMap

__all__ = ["FORMAT", "EmbodimentFileError", "embodiment_from_dict", "embodiment_to_dict",
           "read_embodiment_file", "is_embodiment_path", "BUILTIN_DIR"]

FORMAT = "ttp_rl-embodiment-v1"
#: where the built-in platforms' files live.
BUILTIN_DIR = Path(__file__).resolve().parents[1] / "assets" / "embodiments"
_TOP = {"format", "name", "description", "hands", "fields", "tactile"}
_FIELD = {"field", "slot", "names", "offset"}
_TACTILE = {"sensor", "hands", "options"}


class EmbodimentFileError(ValueError):
    """An embodiment description is malformed; the message names the file and the field."""


def is_embodiment_path(name: str | os.PathLike) -> bool:
    """Whether ``name`` is meant as a file (``.yaml`` / ``.yml``) rather than a registry name."""
    return str(name).endswith((".yaml", ".yml"))


def _names(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, dict):
        extra = set(value) - {"prefix", "count"}
        prefix, count = value.get("prefix"), value.get("count")
        if extra or not isinstance(prefix, str) or isinstance(count, bool) \
                or not isinstance(count, int) or count < 1:
            raise EmbodimentFileError(f"{where}: expected a list of names or {{prefix: <str>, "
                                      f"count: <int >= 1>}}, got {value!r}")
        return tuple(f"{prefix}{i}" for i in range(count))
    if not isinstance(value, list) or not value or not all(isinstance(n, str) for n in value):
        raise EmbodimentFileError(f"{where}: expected a non-empty list of names (strings) or "
                                  f"{{prefix, count}}, got {value!r}")
    return tuple(value)


def _hands(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(h, str) for h in value):
        raise EmbodimentFileError(f"{where}: expected a list of hand names (left, right), "
                                  f"got {value!r}")
    return tuple(value)


def embodiment_from_dict(data: Any, *, source: str = "<dict>") -> Embodiment:
    """Build (not register) the :class:`Embodiment` a parsed description gives; ``source``
    names it in errors."""
    if not isinstance(data, dict):
        raise EmbodimentFileError(f"{source}: expected a mapping at the top, got "
                                  f"{type(data).__name__}")
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise EmbodimentFileError(f"{source}: unknown key(s) {unknown}; expected some of "
                                  f"{sorted(_TOP)}")
    if data.get("format", FORMAT) != FORMAT:
        raise EmbodimentFileError(f"{source}: format: {data.get('format')!r}, expected {FORMAT!r}")
    for key in ("name", "hands", "fields"):
        if key not in data:
            raise EmbodimentFileError(f"{source}: {key}: missing (required: name, hands, fields)")
    name = data["name"]
    if not isinstance(name, str) or not name or is_embodiment_path(name):
        raise EmbodimentFileError(f"{source}: name: expected a non-empty name (not a path), "
                                  f"got {name!r}")
    hands = _hands(data["hands"], f"{source}: hands")
    if not isinstance(data["fields"], list) or not data["fields"]:
        raise EmbodimentFileError(f"{source}: fields: expected a non-empty list, got "
                                  f"{data['fields']!r}")
    fields = []
    for i, entry in enumerate(data["fields"]):
        where = f"{source}: fields[{i}]"
        if not isinstance(entry, dict):
            raise EmbodimentFileError(f"{where}: expected a mapping {{field, slot, names}}, got "
                                      f"{entry!r}")
        bad = sorted(set(entry) - _FIELD)
        missing = [k for k in ("field", "slot", "names") if k not in entry]
        if bad or missing:
            raise EmbodimentFileError(f"{where}: unknown key(s) {bad}, missing {missing}; "
                                      f"expected field, slot, names and optionally offset")
        offset = entry.get("offset", 0)
        if isinstance(offset, bool) or not isinstance(offset, int):
            raise EmbodimentFileError(f"{where}.offset: expected an int, got {offset!r}")
        from ttp_rl.spaces.action import ACTION_SLOTS

        if entry["slot"] not in ACTION_SLOTS:
            raise EmbodimentFileError(f"{where}.slot: unknown slot {entry['slot']!r}; known: "
                                      f"{', '.join(ACTION_SLOTS)}")
        fm = FieldMap(str(entry["field"]), entry["slot"], _names(entry["names"], f"{where}.names"),
                      offset)
        try:
            fm.unified_range()
        except ValueError as e:
            raise EmbodimentFileError(f"{where}: {e}") from None
        fields.append(fm)
    tactile = data.get("tactile") or {}
    if not isinstance(tactile, dict) or sorted(set(tactile) - _TACTILE):
        raise EmbodimentFileError(f"{source}: tactile: expected a mapping with sensor, hands and "
                                  f"optionally options, got {tactile!r}")
    sensor = tactile.get("sensor", "none")
    if sensor not in TACTILE_SENSORS:
        raise EmbodimentFileError(f"{source}: tactile.sensor: unknown kind {sensor!r}; known: "
                                  f"{', '.join(TACTILE_SENSORS)}")
    options = tactile.get("options") or {}
    if not isinstance(options, dict):
        raise EmbodimentFileError(f"{source}: tactile.options: expected a mapping, got "
                                  f"{options!r}")
    try:
        return Embodiment(
            name=name, native_dim=sum(f.size for f in fields), fields=tuple(fields),
            hands=hands, tactile_hands=_hands(tactile.get("hands", []), f"{source}: tactile.hands"),
            tactile_sensor=sensor, description=str(data.get("description", "")),
            tactile_options=options)
    except (ValueError, KeyError) as e:
        raise EmbodimentFileError(f"{source}: {e}") from None


def embodiment_to_dict(emb: Embodiment) -> dict:
    """The description of ``emb`` (what :func:`embodiment_from_dict` reads back)."""
    out: dict[str, Any] = {"format": FORMAT, "name": emb.name, "description": emb.description,
                           "hands": list(emb.hands), "fields": []}
    for f in emb.fields:
        entry: dict[str, Any] = {"field": f.field, "slot": f.slot, "names": list(f.names)}
        if f.offset:
            entry["offset"] = f.offset
        out["fields"].append(entry)
    if emb.tactile_sensor != "none":
        out["tactile"] = {"sensor": emb.tactile_sensor, "hands": list(emb.tactile_hands)}
        if emb.tactile_options:
            out["tactile"]["options"] = dict(emb.tactile_options)
    return out


def read_embodiment_file(path: str | os.PathLike) -> Embodiment:
    """Parse and validate the YAML file ``path`` (safe loader: data only, never code)."""
    import yaml

    path = Path(path).expanduser()
    if not path.is_file():
        raise EmbodimentFileError(f"{path}: no such embodiment file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise EmbodimentFileError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    return embodiment_from_dict(data, source=str(path))
