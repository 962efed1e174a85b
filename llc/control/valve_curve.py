"""Valve curves: steady-state normalised cylinder force F/F_max against PWM duty (%).

The default curve is the seed's (chapter 4.2, Figure 13), measured at 50 Hz PWM and 100 psig
on two cylinder sizes at two strokes, normalised by each cylinder's theoretical maximum force
(supply pressure x piston area) and fitted with a sigmoid:

    Eq. (20)   F/F_max = a / (1 + exp(b - c D)) - e,   a = 1.03, b = 4.3, c = 0.1, e = 0.13
    Eq. (21)   D = 43 - 10 ln(1.03 / (F/F_max + 0.13) - 1)        (= (b - ln(a/(F+e) - 1)) / c)

Eq. (21) is the exact inverse of Eq. (20) (43 = b/c, 10 = 1/c). Consequences the law relies
on: Eq. (20) crosses zero force at D = 43 - 10 ln(1.03/0.13 - 1) = 23.65 % (the seed's "below
about 23 % ... no force"), and reaches only 0.8966 at 100 %; above that no duty is enough,
so Eq. (21) saturates at 100 %. The seed uses the curves "only for F >= 0": a request below
zero force is answered with the zero-force duty (which removes the dead band around zero
effort, 7.1.1), and the forward curve never reports a negative force (a vented chamber is at
zero gauge, not below).

Per valve, a measured look-up table may replace Eq. (21) (section 4.2: "individual valve
curves ... or look-up tables for the 48 valves", after the seed found valves up to 40 % off
Eq. (20)). A table is a piecewise-linear duty -> force curve: duty strictly increasing within
0..100 %, force non-decreasing within 0..1, at least two points. Outside its duty span it
holds its end values; its inverse, within a flat run (e.g. the zero-force run below the onset),
takes the run's highest duty: the duty just before the force starts to rise.

Tick cost (`python -m llc.control.joint_law` measures the law as a whole): Eq. (21) in closed
form is one division and one `math.log`, cheaper in CPython than a 1001-point table with
linear interpolation would be (index, two loads, a multiply-add), so no table is kept for it;
a look-up table's inverse is one C `bisect` and one interpolation.
"""

from __future__ import annotations

import json
import math
from bisect import bisect_right
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from llc.errors import LlcError

if TYPE_CHECKING:
    from config.schema import Robot3Config

# The seed's Eq. (20) fit (chapter 4.2, text under Figure 13).
SEED_A = 1.03
SEED_B = 4.3
SEED_C = 0.1
SEED_E = 0.13

FILE_VERSION = 1
DEFAULT_VALVES = 48


class ValveCurveError(LlcError, ValueError):
    """A valve look-up table or a valve-curve file is unusable; the message says which and why."""


def eq20(duty: float) -> float:
    """Eq. (20) as printed: F/F_max at `duty` % (clamped to 0..100); negative below 23.65 %."""
    d = 0.0 if duty < 0.0 else 100.0 if duty > 100.0 else duty
    return SEED_A / (1.0 + math.exp(SEED_B - SEED_C * d)) - SEED_E


def eq21(force: float) -> float:
    """Eq. (21), the exact inverse of Eq. (20): duty % for normalised force `force`.

    Defined for -e < force < a - e; here force below 0 is taken as 0 (the seed uses it only
    for F >= 0) and force at or above Eq. (20)'s 100 % value gives 100. NaN gives 100 only
    through the comparisons below being false, so callers must not pass NaN (the law checks).
    """
    if force <= 0.0:
        force = 0.0
    elif force >= EQ20_AT_100:
        return 100.0
    return (SEED_B - math.log(SEED_A / (force + SEED_E) - 1.0)) / SEED_C


EQ20_AT_100 = eq20(100.0)  # 0.8966: the most normalised force Eq. (20) predicts
EQ20_ZERO_DUTY = eq21(0.0)  # 23.65 %: the duty at which Eq. (20) crosses zero force


class ValveCurve(Protocol):
    def force(self, duty: float) -> float:
        """Normalised steady-state force (0..1) at `duty` % (0..100)."""
        ...

    def duty(self, force: float) -> float:
        """Duty % (0..100) for normalised force `force` (finite; clamped to the curve)."""
        ...


class SeedCurve:
    """Eq. (20) / Eq. (21), the default curve of every valve."""

    kind = "eq21"

    def force(self, duty: float) -> float:
        f = eq20(duty)
        return f if f > 0.0 else 0.0

    def duty(self, force: float) -> float:
        return eq21(force)


SEED_CURVE = SeedCurve()


class TableCurve:
    """A measured duty -> force table (piecewise linear), validated on construction."""

    kind = "table"

    def __init__(self, duty: Sequence[float], force: Sequence[float], valve: int | None = None) -> None:
        where = f"valve {valve}: " if valve is not None else ""
        self.duty_points, self.force_points = _validated(duty, force, where)
        self._last = len(self.duty_points) - 1

    def force(self, duty: float) -> float:
        ds, fs = self.duty_points, self.force_points
        i = bisect_right(ds, duty)
        if i == 0:
            return fs[0]
        if i > self._last:
            return fs[self._last]
        d0 = ds[i - 1]
        f0 = fs[i - 1]
        return f0 + (duty - d0) * (fs[i] - f0) / (ds[i] - d0)

    def duty(self, force: float) -> float:
        ds, fs = self.duty_points, self.force_points
        i = bisect_right(fs, force)  # first point whose force exceeds the request
        if i == 0:
            return ds[0]
        if i > self._last:
            return ds[self._last]
        f0 = fs[i - 1]  # the highest-duty point of its flat run at or below the request
        d0 = ds[i - 1]
        return d0 + (force - f0) * (ds[i] - d0) / (fs[i] - f0)

    def as_json(self, valve: int) -> dict[str, Any]:
        return {"valve": valve, "duty": list(self.duty_points), "force": list(self.force_points)}


def _validated(duty: Sequence[float], force: Sequence[float], where: str) -> tuple[tuple[float, ...],
                                                                                   tuple[float, ...]]:
    def fail(reason: str) -> ValveCurveError:
        return ValveCurveError(f"{where}{reason}")

    try:
        ds = tuple(_number(v) for v in duty)
        fs = tuple(_number(v) for v in force)
    except (TypeError, ValueError) as exc:
        raise fail(f"duty and force must be lists of numbers ({exc})") from None
    if len(ds) != len(fs):
        raise fail(f"duty has {len(ds)} points but force has {len(fs)}")
    if len(ds) < 2:
        raise fail(f"a table needs at least 2 points, got {len(ds)}")
    for i, (d, f) in enumerate(zip(ds, fs, strict=True)):
        if not 0.0 <= d <= 100.0:
            raise fail(f"duty[{i}] = {d} is outside 0..100 %")
        if not 0.0 <= f <= 1.0:
            raise fail(f"force[{i}] = {f} is outside 0..1 (normalised force)")
    for i in range(1, len(ds)):
        if ds[i] <= ds[i - 1]:
            raise fail(f"duty must be strictly increasing: duty[{i}] = {ds[i]} after {ds[i - 1]}")
        if fs[i] < fs[i - 1]:
            raise fail(f"force must not decrease with duty: force[{i}] = {fs[i]} after {fs[i - 1]}")
    if fs[-1] <= fs[0]:
        raise fail("force never rises: the table cannot be inverted")
    return ds, fs


def _number(value: object) -> float:
    # bool is an int in Python; a JSON true/false in a table is a mistake, not 1/0
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{value!r} is not a number")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{value!r} is not finite")
    return v


class ValveCurves:
    """One curve per valve: Eq. (21) unless a look-up table replaces it.

    `curves` is a tuple replaced whole on every change, so a tick reading `curves[valve]`
    sees either the old set or the new one (one attribute store, atomic under the GIL).
    """

    def __init__(self, valves: int = DEFAULT_VALVES) -> None:
        if not 1 <= valves <= 64:
            raise ValveCurveError(f"valves must be 1..64, got {valves}")
        self.valves = valves
        self.curves: tuple[ValveCurve, ...] = (SEED_CURVE,) * valves

    def curve(self, valve: int) -> ValveCurve:
        return self.curves[valve]

    def set_table(self, valve: int, duty: Sequence[float], force: Sequence[float]) -> None:
        self._check_valve(valve)
        table = TableCurve(duty, force, valve)
        self._replace(valve, table)

    def reset(self, valve: int) -> None:
        """Back to Eq. (21)."""
        self._check_valve(valve)
        self._replace(valve, SEED_CURVE)

    def tables(self) -> dict[int, TableCurve]:
        return {v: c for v, c in enumerate(self.curves) if isinstance(c, TableCurve)}

    def describe(self) -> list[str]:
        """Per valve, which curve is active ("eq21" or "table"): for the logged config."""
        return ["table" if isinstance(c, TableCurve) else "eq21" for c in self.curves]

    # ---- file ---------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """Every valve's table; a valve on Eq. (21) is written as Eq. (20) sampled at 0 %, at
        its zero-force duty (23.65 %, so the onset survives) and at 24..100 % in 1 % steps, so
        the file always holds all the valves (what `robot3 calibrate valves` will write)."""
        rows = []
        eq20_duties = [0.0, EQ20_ZERO_DUTY, *(float(d) for d in range(24, 101))]
        for v, c in enumerate(self.curves):
            if isinstance(c, TableCurve):
                rows.append(c.as_json(v))
            else:
                duties = eq20_duties
                rows.append({"valve": v, "duty": duties, "force": [c.force(d) for d in duties]})
        return {"version": FILE_VERSION, "valves": rows}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n", encoding="utf-8")

    @classmethod
    def from_json(cls, data: object, valves: int = DEFAULT_VALVES,
                  source: str = "valve curves") -> ValveCurves:
        """Tables from a parsed file; valves the file does not list keep Eq. (21)."""
        def fail(reason: str) -> ValveCurveError:
            return ValveCurveError(f"{source}: {reason}")

        if not isinstance(data, dict):
            raise fail("the file must hold a JSON object")
        if data.get("version") != FILE_VERSION:
            raise fail(f"unsupported version {data.get('version')!r} (expected {FILE_VERSION})")
        rows = data.get("valves")
        if not isinstance(rows, list):
            raise fail("'valves' must be a list of {valve, duty, force} objects")
        curves = cls(valves)
        seen: set[int] = set()
        for i, row in enumerate(rows):
            if not isinstance(row, dict):
                raise fail(f"valves[{i}] is not an object")
            valve = row.get("valve")
            if isinstance(valve, bool) or not isinstance(valve, int) or not 0 <= valve < valves:
                raise fail(f"valves[{i}]: 'valve' must be an integer 0..{valves - 1}, got {valve!r}")
            if valve in seen:
                raise fail(f"valve {valve}: listed twice")
            seen.add(valve)
            duty, force = row.get("duty"), row.get("force")
            if not isinstance(duty, list) or not isinstance(force, list):
                raise fail(f"valve {valve}: 'duty' and 'force' must be lists of numbers")
            try:
                curves.set_table(valve, duty, force)
            except ValveCurveError as exc:
                raise fail(str(exc)) from None
        return curves

    @classmethod
    def load(cls, path: str | Path, valves: int = DEFAULT_VALVES) -> ValveCurves:
        source = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise ValveCurveError(f"{source}: cannot read ({exc.strerror or exc})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValveCurveError(f"{source}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
        return cls.from_json(data, valves, source)

    def _check_valve(self, valve: int) -> None:
        if not 0 <= valve < self.valves:
            raise ValveCurveError(f"valve {valve} is outside 0..{self.valves - 1}")

    def _replace(self, valve: int, curve: ValveCurve) -> None:
        new = list(self.curves)
        new[valve] = curve
        self.curves = tuple(new)


ATTACHMENT_NAME = "valve_curves.json"  # the active curve set in the LLC's log (llc.mcap)


def curves_from_config(cfg: Robot3Config) -> ValveCurves:
    """The curve set `llc.valve_curves` names (ValveCurveError naming the file and what is
    wrong), or Eq. (21) for every valve when it is empty."""
    path = cfg.llc.valve_curves
    if not path:
        return ValveCurves(cfg.robot.valves)
    return ValveCurves.load(path, cfg.robot.valves)
