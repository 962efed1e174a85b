"""The LLC's run-time parameters behind PARAM_SET / PARAM_GET, applied to its law.

The ids and what each accepts are the protocol's (`protocol.params`); here each set reaches the
law (staged with the rest of the hand-off: `llc.commits`) and each get answers what was set.
A set is validated where it enters (an unknown id gets STATUS_UNKNOWN_PARAM, a value outside its
range STATUS_OUT_OF_RANGE, and nothing changes); a change is reported to `on_change(name, old,
new)` for the log. Only with the `CommandedLaw` (the position modes); the bare open-loop law
has no parameters.

Load feedback (0x0300 + j): only the CTF joints have a non-zero default lever (the leg's
vertical load at the standing pose, `llc.control.strain`); on any other joint a gain is accepted
and stored but gives no torque until that joint is configured with a direction and lever.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from llc.control.commanded import CommandedLaw
from llc.control.strain import LegLoadFeedback
from protocol import catalog as cat
from protocol.params import TRACKING, accepts, kind_of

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
        found = kind_of(param_id, len(self.names))
        if found is None:
            return None
        kind, joint = found
        if kind == "load_feedback" and self._load() is None:
            return None  # a law built without the hook
        if kind in TRACKING and self.law.tracking is None:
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
        if not accepts(kind, value):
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
