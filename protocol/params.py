"""PARAM_SET / PARAM_GET parameter ids: one id per joint and setting, and what each accepts.

The wire's meaning of a parameter id, for both ends (the HLC sets them, the LLC applies them
to its law: `llc.params`).

| id | setting | values |
|---|---|---|
| 0x0100 + j | lead compensation of joint j's position error (`llc.control.filters`) | 0 off, 1 on |
| 0x0200 + j | coactivation of joint j in the position modes: both valves' base duty | 0..100 % |
| 0x0300 + j | positive load feedback gain G_f of joint j (seed 7.1.4, `llc.control.strain`) | 0..1 (0 off) |
| 0x0400 + j | velocity feed-forward B_v of joint j on its set-point's rate (`tracking`) | 0..100 N m s/rad |
| 0x0500 + j | integral gain K_i of joint j on its position error (0 clears it) | 0..1000 N m/(rad s) |
| 0x0600 + j | lead t_L of joint j's velocity feed-forward (`llc.control.tracking`) | 0..0.2 s |

The three set-point tracking settings (0x0400-0x0600) are 0 (off) by default. Load feedback:
G_f > 1 (the seed keeps G_f <= 1: beyond it stability needs a free mass and passive damping),
below 0 or NaN is out of range.
"""

from __future__ import annotations

import math

LEAD_BASE = 0x0100
COACTIVATION_BASE = 0x0200
LOAD_FEEDBACK_BASE = 0x0300
VELOCITY_FF_BASE = 0x0400
INTEGRAL_BASE = 0x0500
FF_LEAD_BASE = 0x0600
KINDS = {LEAD_BASE: "lead", COACTIVATION_BASE: "coactivation", LOAD_FEEDBACK_BASE: "load_feedback",
         VELOCITY_FF_BASE: "velocity_ff", INTEGRAL_BASE: "integral", FF_LEAD_BASE: "ff_lead"}
RANGES = {"coactivation": 100.0, "velocity_ff": 100.0, "integral": 1000.0, "ff_lead": 0.2}  # 0..this
TRACKING = ("velocity_ff", "integral", "ff_lead")


def kind_of(param_id: int, joints: int) -> tuple[str, int] | None:
    """(setting, joint) of an id, None for an id no joint of `joints` has."""
    base, joint = param_id & 0xFF00, param_id & 0x00FF
    kind = KINDS.get(base)
    if joint >= joints or kind is None:
        return None
    return kind, joint


def accepts(kind: str, value: float) -> bool:
    """Whether a setting takes this value (anything else is STATUS_OUT_OF_RANGE)."""
    if kind == "lead":
        return value in (0.0, 1.0)
    if kind == "load_feedback":
        return 0.0 <= value <= 1.0  # NaN fails too
    return math.isfinite(value) and 0.0 <= value <= RANGES[kind]
