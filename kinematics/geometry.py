"""Robot 3's leg geometry: shoulders, segments, joint kinds and axes, the standing pose.

The numbers are this project's estimates (docs/ROBOT.md gives the reasoning); the seed fixes
only the overall size and mass and the front foot's workspace (section 5.8). Frame: the body
frame, +x forward, +y left, +z up, origin at the body centre. Left legs are given; the right
legs mirror y (`side` = +1 left, -1 right).

Chain of one leg (every joint a hinge at its segment's origin, axes from `joint_axis`):
shoulder (`shoulder_x_m`, side `shoulder_y_m`, 0) -> the body-coxa joints in the order of
`JOINT_KINDS` (those the leg has) -> the coxa, `coxa_m` straight down -> a fixed turn of
-side `FEMUR_OFFSET_RAD` about x, then `ctf` -> the femur, `femur_m` along side y -> `ft` ->
the tibia, `tibia_m` along side y to the foot centre (the centre of the foot sphere of radius
`FOOT_RADIUS_M`; its lowest point is that much lower on level ground).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from config.schema import RobotConfig

FOOT_RADIUS_M = 0.0125
STAND_DEPTH_M = 0.20  # shoulder above the foot centre in the default standing pose (~8 in)

JOINT_KINDS = ("bc_gamma", "bc_beta", "bc_alpha", "ctf", "ft")


@dataclass(frozen=True)
class LegGeometry:
    """One leg's shoulder position (left side; the right side mirrors y) and segment data."""

    shoulder_x_m: float
    shoulder_y_m: float
    coxa_m: float
    femur_m: float
    tibia_m: float
    coxa_kg: float
    femur_kg: float
    tibia_kg: float  # foot included


# Index by leg number 1 (front), 2 (middle), 3 (rear). docs/ROBOT.md gives the reasoning.
LEG_GEOMETRY: dict[int, LegGeometry] = {
    1: LegGeometry(0.22, 0.076, 0.10, 0.11, 0.14, 0.35, 0.25, 0.25),
    2: LegGeometry(0.03, 0.076, 0.10, 0.13, 0.16, 0.35, 0.30, 0.30),
    3: LegGeometry(-0.16, 0.076, 0.10, 0.16, 0.19, 0.35, 0.35, 0.35),
}
FEMUR_OFFSET_RAD = math.radians(45.0)  # at ctf = 0 the femur points 45 deg below horizontal


def leg_geometry(leg: str) -> LegGeometry:
    """The geometry of leg "L1".."R3"."""
    return LEG_GEOMETRY[int(leg[1])]


def side_of(leg: str) -> float:
    """+1.0 for a left leg, -1.0 for a right one."""
    return 1.0 if leg[0] == "L" else -1.0


def joint_axis(kind: str, side: float) -> tuple[float, float, float]:
    """Joint axis in the segment's frame; signs make positive angles mean the same motion on both
    sides: gamma positive = foot forward (protraction about the vertical), beta positive = foot
    backward (retraction about the lateral axis), alpha positive = leg plane turned foot-backward
    about the coxa, ctf positive = femur up, ft positive = tibia flexed down (0 = straight)."""
    axes = {
        "bc_gamma": (0.0, 0.0, -side),
        "bc_beta": (0.0, 1.0, 0.0),
        "bc_alpha": (0.0, 0.0, side),
        "ctf": (side, 0.0, 0.0),
        "ft": (-side, 0.0, 0.0),
    }
    return axes[kind]


def standing_angle(leg: str, kind: str) -> float:
    """The default standing pose: coxa vertical, tibia vertical, shoulder STAND_DEPTH_M above the
    foot centre (femur elevation e above horizontal: ctf = e + FEMUR_OFFSET_RAD, ft = e + 90 deg)."""
    g = LEG_GEOMETRY[int(leg[1])]
    elevation = math.asin((g.coxa_m + g.tibia_m - STAND_DEPTH_M) / g.femur_m)
    return {"ctf": elevation + FEMUR_OFFSET_RAD, "ft": elevation + math.pi / 2}.get(kind, 0.0)


def leg_joints(robot: RobotConfig) -> list[tuple[str, list[str]]]:
    """Legs in config order with their joint kinds, checked to be contiguous and chain-ordered."""
    legs: list[tuple[str, list[str]]] = []
    for joint in robot.joints:
        leg, _, kind = joint.name.partition(".")
        if leg != joint.leg or kind not in JOINT_KINDS:
            raise ValueError(f"joint {joint.name}: name must be '<leg>.<{'|'.join(JOINT_KINDS)}>'")
        if len(leg) != 2 or leg[0] not in "LR" or leg[1] not in "123":
            raise ValueError(f"joint {joint.name}: leg must be L1..R3")
        if not legs or legs[-1][0] != leg:
            if any(name == leg for name, _ in legs):
                raise ValueError(f"joints of leg {leg} must be contiguous in the config")
            legs.append((leg, []))
        kinds = legs[-1][1]
        if kinds and JOINT_KINDS.index(kind) <= JOINT_KINDS.index(kinds[-1]):
            raise ValueError(f"joint {joint.name}: a leg's joints must follow {JOINT_KINDS}")
        kinds.append(kind)
    for leg, kinds in legs:
        if kinds[-2:] != ["ctf", "ft"] or len(kinds) < 3:
            raise ValueError(f"leg {leg} needs a body-coxa joint, ctf and ft")
    return legs
