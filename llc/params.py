"""The LLC's run-time parameters behind PARAM_SET / PARAM_GET, one id per joint and setting.

| id | setting | values |
|---|---|---|
| 0x0100 + j | lead compensation of joint j's position error (`llc.control.filters`) | 0 off, 1 on |
| 0x0200 + j | coactivation of joint j in the position modes: both valves' base duty | 0..100 % |

A set is validated where it enters (an unknown id gets STATUS_UNKNOWN_PARAM, a value outside its
range STATUS_OUT_OF_RANGE, and nothing changes); a change is reported to `on_change(name, old,
new)` for the log. Only with the `CommandedLaw` (the position modes); the bare open-loop law
has no parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from llc.control.commanded import CommandedLaw
from protocol import catalog as cat

LEAD_BASE = 0x0100
COACTIVATION_BASE = 0x0200

OnChange = Callable[[str, float, float], None]


class LlcParams:
    def __init__(self, law: CommandedLaw, joint_names: Sequence[str],
                 on_change: OnChange | None = None) -> None:
        self.law = law
        self.names = tuple(joint_names)
        self.on_change = on_change

    def _lookup(self, param_id: int) -> tuple[str, int] | None:
        base, joint = param_id & 0xFF00, param_id & 0x00FF
        if joint >= len(self.names) or base not in (LEAD_BASE, COACTIVATION_BASE):
            return None
        return ("lead" if base == LEAD_BASE else "coactivation"), joint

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
        ok = (value in (0.0, 1.0)) if kind == "lead" else (math.isfinite(value) and 0.0 <= value <= 100.0)
        if not ok:
            return cat.TxnResult(txn=message.txn, status=cat.STATUS_OUT_OF_RANGE)
        old = self._value(kind, joint)
        if kind == "lead":
            assert self.law.lead is not None
            self.law.lead.enable(joint, value == 1.0)
        else:
            self.law.coactivation[joint] = value
        if self.on_change is not None and old != value:
            self.on_change(f"{self.names[joint]}.{kind}", old, value)
        return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)

    def _value(self, kind: str, joint: int) -> float:
        if kind == "lead":
            return 1.0 if self.law.lead is not None and self.law.lead.enabled(joint) else 0.0
        return float(self.law.coactivation[joint])
