"""The LLC's run-time parameters behind PARAM_SET / PARAM_GET, one id per joint and setting.

| id | setting | values |
|---|---|---|
| 0x0100 + j | lead compensation of joint j's position error (`llc.control.filters`) | 0 off, 1 on |
| 0x0200 + j | coactivation of joint j in the position modes: both valves' base duty | 0..100 % |
| 0x0300 + j | positive load feedback gain G_f of joint j (seed 7.1.4, `llc.control.strain`) | 0..1 (0 off) |
| 0x0400 + j | velocity feed-forward B_v of joint j on its set-point's rate (`tracking`) | 0..100 N m s/rad |
| 0x0500 + j | integral gain K_i of joint j on its position error (0 clears it) | 0..1000 N m/(rad s) |
| 0x0600 + j | lead t_L of joint j's velocity feed-forward (`llc.control.tracking`) | 0..0.2 s |

The three set-point tracking settings (0x0400-0x0600) are 0 (off) by default.

A set is validated where it enters (an unknown id gets STATUS_UNKNOWN_PARAM, a value outside its
range STATUS_OUT_OF_RANGE, and nothing changes); a change is reported to `on_change(name, old,
new)` for the log. Only with the `CommandedLaw` (the position modes); the bare open-loop law
has no parameters.

Load feedback (0x0300 + j): G_f > 1 (the seed keeps G_f <= 1: beyond it stability needs a free
mass and passive damping), below 0 or NaN is STATUS_OUT_OF_RANGE. Off (0) by default for every
joint. Only the CTF joints have a non-zero default lever (the leg's vertical load at the
standing pose, `llc.control.strain`); on any other joint a gain is accepted and stored but
gives no torque until that joint is configured with a direction and lever.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from llc.control.commanded import CommandedLaw
from llc.control.strain import LegLoadFeedback
from protocol import catalog as cat

LEAD_BASE = 0x0100
COACTIVATION_BASE = 0x0200
LOAD_FEEDBACK_BASE = 0x0300
VELOCITY_FF_BASE = 0x0400
INTEGRAL_BASE = 0x0500
FF_LEAD_BASE = 0x0600
_KINDS = {LEAD_BASE: "lead", COACTIVATION_BASE: "coactivation", LOAD_FEEDBACK_BASE: "load_feedback",
          VELOCITY_FF_BASE: "velocity_ff", INTEGRAL_BASE: "integral", FF_LEAD_BASE: "ff_lead"}
_RANGES = {"coactivation": 100.0, "velocity_ff": 100.0, "integral": 1000.0, "ff_lead": 0.2}  # 0..this
_TRACKING = ("velocity_ff", "integral", "ff_lead")

OnChange = Callable[[str, float, float], None]


class LlcParams:
    def __init__(self, law: CommandedLaw, joint_names: Sequence[str],
                 on_change: OnChange | None = None) -> None:
        self.law = law
        self.names = tuple(joint_names)
        self.on_change = on_change
        # the values set, by (kind, joint): what PARAM_GET answers before the tick has adopted them
        self._set: dict[tuple[str, int], float] = {}

    def _lookup(self, param_id: int) -> tuple[str, int] | None:
        base, joint = param_id & 0xFF00, param_id & 0x00FF
        kind = _KINDS.get(base)
        if joint >= len(self.names) or kind is None:
            return None
        if kind == "load_feedback" and self._load() is None:
            return None  # a law built without the hook
        if kind in _TRACKING and self.law.tracking is None:
            return None
        return kind, joint

    def get(self, message: cat.ParamGet) -> cat.ParamValue:
        found = self._lookup(message.param_id)
        if found is None:
            return cat.ParamValue(txn=message.txn, param_id=message.param_id, value=0.0,
                                  status=cat.STATUS_UNKNOWN_PARAM)
        return cat.ParamValue(txn=message.txn, param_id=message.param_id, value=self._value(*found),
                              status=cat.STATUS_OK)

    def set(self, message: cat.ParamSet) -> cat.TxnResult:
        found = self._lookup(message.param_id)
        if found is None:
            return cat.TxnResult(txn=message.txn, status=cat.STATUS_UNKNOWN_PARAM)
        kind, joint = found
        value = message.value
        if kind == "lead":
            ok = value in (0.0, 1.0)
        elif kind == "load_feedback":
            ok = 0.0 <= value <= 1.0  # NaN fails too
        else:
            ok = math.isfinite(value) and 0.0 <= value <= _RANGES[kind]
        if not ok:
            return cat.TxnResult(txn=message.txn, status=cat.STATUS_OUT_OF_RANGE)
        old = self._value(kind, joint)
        law = self.law
        if kind == "lead":
            assert law.lead is not None
            law.hand_over(law.lead.enable, joint, value == 1.0)
        elif kind == "load_feedback":
            load = self._load()
            assert load is not None
            law.hand_over(load.set_gain, joint, value)
        elif kind == "velocity_ff":
            assert law.tracking is not None
            law.hand_over(law.tracking.set_velocity_ff, joint, value)
        elif kind == "integral":
            assert law.tracking is not None
            law.hand_over(law.tracking.set_integral_gain, joint, value)
        elif kind == "ff_lead":
            assert law.tracking is not None
            law.hand_over(law.tracking.set_lead, joint, value)
        else:
            law.coactivation[joint] = value  # the link side's own: read when set-points are published
        self._set[kind, joint] = value
        if self.on_change is not None and old != value:
            self.on_change(f"{self.names[joint]}.{kind}", old, value)
        return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)

    def _value(self, kind: str, joint: int) -> float:
        """The value set last (the law may not have adopted it yet), else the law's own."""
        if (kind, joint) in self._set:
            return self._set[kind, joint]
        if kind == "lead":
            return 1.0 if self.law.lead is not None and self.law.lead.enabled(joint) else 0.0
        if kind == "load_feedback":
            load = self._load()
            return 0.0 if load is None else load.gain(joint)
        tracking = self.law.tracking
        if kind == "velocity_ff":
            return 0.0 if tracking is None else tracking.velocity_ff[joint]
        if kind == "integral":
            return 0.0 if tracking is None else tracking.integral_gain[joint]
        if kind == "ff_lead":
            return 0.0 if tracking is None else tracking.lead_s[joint]
        return float(self.law.coactivation[joint])

    def _load(self) -> LegLoadFeedback | None:
        hook = self.law.spring.load_feedback
        return hook if isinstance(hook, LegLoadFeedback) else None
