"""The synthetic generator's task distribution: hands, objects, verbs, grasps and instructions.

An episode is one or two hands and one primitive object on the table (``stack`` and ``insert``
add a second, the target). :func:`sample_episode_spec` draws the acting hand (right 0.55, left
0.3, both 0.15: the paper's H-Tac has both hands, the right stronger), the verb, the grasp, the
object (shape, size class, colour, placement) and the hand's start pose;
:mod:`ttp_rl.data.synthetic_scripts` turns a spec into per-frame hand and object poses. The verbs
(:data:`VERBS`, led by ``grasp`` as the paper's instruction prefixes are) cover the paper's data
and the ported tasks:

================ ===================================================================== =======
verb             motion                                                                 hands
================ ===================================================================== =======
``grasp``        grasp (by the object's size: pinch, tripod, top or power), hold, let go one
``lift``         grasp, lift 10-16 cm, hold (two-handed: a large box between the palms) one/two
``place``        grasp, carry to the back of the table, put down                        one
``move``         grasp, carry 12-18 cm sideways, put down                               one
``push``         fingers behind the object, push it 8-14 cm forward                     one
``stack``        grasp, put it on top of the target object                              one
``insert``       pinch a peg, lower it into the target (a box standing for a socket)   one
``pour``         power-grasp, lift, tilt 70-100 deg and back, put down                  one
``wipe``         power-grasp a box, press and slide it on the table (and ``erase``)    one
``squeeze``      power-grasp, squeeze twice                                             one
``pinch``        pinch, lift 3-5 cm, put back                                           one
``peel``         two fingertips stroke the object's top three times                    one
``fold``         pinch a flat box's far edge, lift and turn it toward the near side     one
``hold``         the left hand holds the object, the right strokes its top             two
================ ===================================================================== =======

A left-hand episode is drawn and scripted in the right hand's frame and mirrored (``x -> -x``):
the table, the camera's view aside, is symmetric. Nothing is simulated; the scripts are
kinematic and deterministic given the spec.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttp_rl.data.primitives import Primitive

__all__ = ["VERBS", "SIDES", "SHAPES", "COLOURS", "EpisodeSpec", "sample_episode_spec",
           "instruction"]

#: verb -> sampling weight (``grasp`` leads, as in the paper's prefix statistics).
VERBS: dict[str, float] = {
    "grasp": 0.18, "lift": 0.1, "place": 0.07, "move": 0.08, "push": 0.07, "stack": 0.06,
    "insert": 0.05, "pour": 0.06, "wipe": 0.05, "erase": 0.03, "squeeze": 0.05, "pinch": 0.05,
    "peel": 0.05, "fold": 0.04, "hold": 0.06,
}  # fmt: skip
#: acting hand -> weight; "both" is drawn for the two-handed verbs (lift, hold) only.
SIDES: dict[str, float] = {"right": 0.55, "left": 0.3, "both": 0.15}
_TWO_HANDED = {"lift": "both", "hold": "both"}
#: shape kind -> noun in the instruction.
SHAPES: dict[str, str] = {"box": "box", "sphere": "ball", "cylinder": "cylinder", "capsule": "capsule"}
#: colour name -> RGBA.
COLOURS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.7, 0.2, 1.0),
    "blue": (0.1, 0.25, 0.9, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
    "purple": (0.55, 0.15, 0.75, 1.0),
    "white": (0.92, 0.92, 0.92, 1.0),
    "orange": (0.98, 0.5, 0.05, 1.0),
    "cyan": (0.1, 0.8, 0.85, 1.0),
}
#: verbs whose object kind is fixed or restricted
_KINDS = {"wipe": ("box",), "erase": ("box",), "fold": ("box",), "pour": ("cylinder", "capsule"),
          "insert": ("cylinder", "capsule"), "peel": ("box", "capsule", "cylinder"),
          "hold": ("box", "cylinder")}


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything random about one episode (sampled by :func:`sample_episode_spec`).

    Positions are in the scene's frame for the right hand (a left-hand episode is mirrored when
    scripted); ``side`` is the acting hand (``"both"``: a two-handed verb).
    """

    verb: str
    side: str
    grasp: str
    shape: Primitive
    size_word: str
    colour: str
    object_xy: tuple[float, float]
    object_yaw: float
    table_rgba: tuple[float, float, float, float]
    start_position: tuple[float, float, float]
    start_yaw: float
    start_curl: float
    approach_yaw: float
    amount: float  # verb-specific distance (m) or angle (rad, pour)
    reach_frames: int
    direction: str = ""  # move: "left" / "right"
    target: Primitive | None = None  # stack / insert: the object it goes on or into
    target_xy: tuple[float, float] | None = None
    target_colour: str | None = None


def _shape(rng: np.random.Generator, kind: str, large: bool, verb: str) -> Primitive:
    scale = rng.uniform(1.15, 1.45) if large else rng.uniform(0.8, 1.0)
    if verb == "fold":  # a flat box: a folded cloth or sheet stand-in
        return Primitive("box", (float(rng.uniform(0.03, 0.04)), float(rng.uniform(0.025, 0.035)),
                                 float(rng.uniform(0.004, 0.008))))
    if verb == "hold":  # tall, held by its side
        if kind == "box":
            return Primitive("box", (float(rng.uniform(0.03, 0.04)), float(rng.uniform(0.03, 0.04)),
                                     float(rng.uniform(0.05, 0.065))))
        return Primitive("cylinder", (float(rng.uniform(0.03, 0.035)),
                                      float(rng.uniform(0.05, 0.065))))
    if verb == "lift" and large:  # two-handed: a box as wide as the hands' span
        return Primitive("box", (float(rng.uniform(0.05, 0.07)), float(rng.uniform(0.035, 0.05)),
                                 float(rng.uniform(0.05, 0.065))))
    if kind == "box":
        return Primitive("box", tuple(float(s) for s in rng.uniform(0.02, 0.03, 3) * scale))
    if kind == "sphere":
        return Primitive("sphere", (float(rng.uniform(0.024, 0.03) * scale),))
    if kind == "cylinder":
        return Primitive("cylinder", (float(rng.uniform(0.02, 0.026) * scale),
                                      float(rng.uniform(0.025, 0.04) * scale)))
    return Primitive("capsule", (float(rng.uniform(0.018, 0.024) * scale),
                                 float(rng.uniform(0.012, 0.02) * scale)))


def _grasp_kind(rng: np.random.Generator, verb: str, side: str, large: bool) -> str:
    if side == "both":
        return "side"
    if verb in ("pinch", "insert", "fold"):
        return "pinch"
    if verb in ("pour", "wipe", "erase", "squeeze"):
        return "power"
    if verb in ("push", "peel"):
        return "none"
    if large:
        return ("power", "top")[int(rng.random() < 0.3)]
    return ("pinch", "tripod", "top")[int(rng.choice(3, p=[0.4, 0.4, 0.2]))]


def sample_episode_spec(rng: np.random.Generator) -> EpisodeSpec:
    """Draw one episode's spec from ``rng`` (deterministic for a seeded generator)."""
    verbs = list(VERBS)
    weights = np.array(list(VERBS.values()))
    verb = verbs[int(rng.choice(len(verbs), p=weights / weights.sum()))]
    if verb == "hold":
        side = "both"
    elif verb == "lift":
        side = list(SIDES)[int(rng.choice(3, p=np.array(list(SIDES.values()))))]
    else:
        side = ("right", "left")[int(rng.random() < SIDES["left"] / (1 - SIDES["both"]))]
    two = side == "both"
    kinds = _KINDS.get(verb, tuple(SHAPES))
    kind = kinds[int(rng.integers(len(kinds)))]
    large = True if two else bool(rng.random() < 0.5)
    if verb in ("pinch", "insert"):
        large = False
    shape = _shape(rng, kind, large, verb)
    grasp = _grasp_kind(rng, verb, side, large)
    colour = list(COLOURS)[int(rng.integers(len(COLOURS)))]
    direction = ("left", "right")[int(rng.random() < 0.5)] if verb == "move" else ""
    x_lo, x_hi = ((-0.02, 0.14) if direction == "left" else (-0.14, 0.02) if direction == "right"
                  else (-0.02, 0.02) if two else (-0.1, 0.1))
    y_hi = 0.02 if verb in ("place", "stack", "insert") else 0.0 if verb == "push" else 0.08
    xy = (float(rng.uniform(x_lo, x_hi)), float(rng.uniform(-0.08, y_hi)))
    target = target_xy = target_colour = None
    if verb in ("stack", "insert"):  # the target: a box, or a cylinder under a box (one a kind)
        height = float(rng.uniform(0.02, 0.03))
        target = (Primitive("cylinder", (0.035, height)) if kind == "box"
                  else Primitive("box", (0.035, 0.035, height)))
        target_xy = (xy[0] + float(rng.uniform(-0.04, 0.04)),
                     xy[1] + float(rng.uniform(0.12, 0.16)))
        target_colour = list(COLOURS)[int(rng.integers(len(COLOURS)))]
    tint = rng.uniform(0.75, 1.0, 3)
    amount = {"lift": (0.1, 0.16), "move": (0.12, 0.18), "place": (0.14, 0.2), "push": (0.08, 0.14),
              "grasp": (0.06, 0.09), "pour": (1.2, 1.75), "wipe": (0.04, 0.07),
              "erase": (0.04, 0.07), "pinch": (0.03, 0.05), "peel": (0.05, 0.07),
              "fold": (0.05, 0.07), "hold": (0.03, 0.05)}.get(verb, (0.06, 0.09))  # fmt: skip
    return EpisodeSpec(
        verb=verb, side=side, grasp=grasp, shape=shape,
        size_word="large" if large else "small", colour=colour, object_xy=xy,
        object_yaw=float(rng.uniform(-np.pi, np.pi)) if kind == "box" and not two
        and verb not in ("wipe", "erase", "fold") else 0.0,
        table_rgba=(float(tint[0]), float(tint[1]), float(tint[2]), 1.0),
        start_position=(float(rng.uniform(0.06, 0.2)), float(rng.uniform(-0.3, -0.2)),
                        float(rng.uniform(0.1, 0.18))),
        start_yaw=float(rng.uniform(-0.4, 0.2)), start_curl=float(rng.uniform(0.15, 0.4)),
        approach_yaw=float(rng.uniform(-0.25, 0.25)), amount=float(rng.uniform(*amount)),
        reach_frames=int(rng.integers(12, 17)), direction=direction, target=target,
        target_xy=target_xy, target_colour=target_colour,
    )  # fmt: skip


def instruction(spec: EpisodeSpec) -> str:
    """The episode's language instruction, led by its verb, naming the object (and hands)."""
    noun = f"{spec.size_word} {spec.colour} {SHAPES[spec.shape.kind]}"
    hand = f" with the {spec.side} hand" if spec.side != "both" and spec.verb in (
        "grasp", "pinch", "squeeze") else ""  # fmt: skip
    target = (f"{spec.target_colour} {SHAPES[spec.target.kind]}" if spec.target is not None
              else "")
    if spec.verb == "move":  # a left-hand episode is the mirror image of its script
        way = spec.direction if spec.side != "left" else {"left": "right", "right": "left"}[
            spec.direction]
        return f"move the {noun} to the {way}"
    if spec.verb == "place":
        return f"place the {noun} at the back of the table"
    if spec.verb == "push":
        return f"push the {noun} forward"
    if spec.verb == "stack":
        return f"stack the {noun} on the {target}"
    if spec.verb == "insert":
        return f"insert the {noun} into the {target}"
    if spec.verb == "pour":
        return f"pour from the {noun}"
    if spec.verb in ("wipe", "erase"):
        return f"{spec.verb} the table with the {noun}"
    if spec.verb == "peel":
        return f"peel the {noun}"
    if spec.verb == "fold":
        return f"fold the {spec.colour} sheet"
    if spec.verb == "hold":
        return f"hold the {noun} and wipe it"  # the left hand holds, the right wipes
    if spec.verb == "lift" and spec.side == "both":
        return f"lift the {noun} with both hands"
    return f"{spec.verb} the {noun}{hand}"
