"""llc.control.valve_curve: the seed's Eq. (20)/(21) and the per-valve look-up tables (4.2)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import pytest

from llc.control.valve_curve import (
    EQ20_AT_100,
    EQ20_ZERO_DUTY,
    SEED_CURVE,
    TableCurve,
    ValveCurveError,
    ValveCurves,
    eq20,
    eq21,
)


def test_seed_numbers() -> None:
    # Eq. (20) F = 1.03/(1 + e^(4.3 - 0.1 D)) - 0.13, by hand at three duties
    assert eq20(43.0) == pytest.approx(1.03 / 2 - 0.13)  # the sigmoid's midpoint: 0.385
    assert eq20(0.0) == pytest.approx(1.03 / (1 + math.exp(4.3)) - 0.13)  # -0.116: below zero
    assert pytest.approx(0.89657, abs=1e-5) == EQ20_AT_100
    # the seed: "commanded duty cycles below about 23% simply produce no force output"
    assert pytest.approx(23.651, abs=1e-3) == EQ20_ZERO_DUTY
    assert abs(eq20(EQ20_ZERO_DUTY)) < 1e-12
    # Eq. (21) D = 43 - 10 ln(1.03/(F + 0.13) - 1), by hand at F = 0.5
    assert eq21(0.5) == pytest.approx(43 - 10 * math.log(1.03 / 0.63 - 1))
    assert eq21(0.5) == pytest.approx(47.5426, abs=1e-4)


def test_eq21_inverts_eq20_exactly() -> None:
    for i in range(0, 1001):
        d = EQ20_ZERO_DUTY + (100.0 - EQ20_ZERO_DUTY) * i / 1000
        assert eq21(eq20(d)) == pytest.approx(d, abs=1e-9)
    for i in range(0, 897):
        f = i / 1000
        assert eq20(eq21(f)) == pytest.approx(f, abs=1e-12)


def test_eq21_saturates_and_is_monotone() -> None:
    assert eq21(-0.5) == eq21(0.0) == EQ20_ZERO_DUTY  # used only for F >= 0 (the seed)
    assert eq21(EQ20_AT_100) == 100.0
    assert eq21(0.95) == eq21(5.0) == 100.0  # more than Eq. (20) can give: full on
    duties = [eq21(i / 500) for i in range(501)]
    assert all(b >= a for a, b in itertools.pairwise(duties))
    assert all(0.0 <= d <= 100.0 for d in duties)


def test_seed_curve_force_never_negative() -> None:
    assert SEED_CURVE.force(10.0) == 0.0
    assert SEED_CURVE.force(-5.0) == 0.0
    assert SEED_CURVE.force(150.0) == pytest.approx(EQ20_AT_100)
    assert SEED_CURVE.force(60.0) == pytest.approx(eq20(60.0))


def test_table_interpolation_by_hand() -> None:
    t = TableCurve([10, 20, 60, 100], [0.0, 0.0, 0.4, 0.8])
    assert t.force(40.0) == pytest.approx(0.2)
    assert t.force(80.0) == pytest.approx(0.6)
    assert t.force(5.0) == 0.0 and t.force(100.0) == pytest.approx(0.8)
    assert t.duty(0.2) == pytest.approx(40.0)
    assert t.duty(0.7) == pytest.approx(90.0)
    assert t.duty(0.0) == 20.0  # a flat run: its highest duty, where the force starts rising
    assert t.duty(-1.0) == 10.0  # below the table: its first point
    assert t.duty(0.9) == 100.0  # above: its last point
    for i in range(1, 80):
        f = i / 100
        assert t.force(t.duty(f)) == pytest.approx(f)


@pytest.mark.parametrize(("duty", "force", "words"), [
    ([0, 50], [0.0], "2 points"),
    ([50], [0.3], "at least 2 points"),
    ([0, 50, 40], [0.0, 0.3, 0.4], "duty must be strictly increasing"),
    ([0, 50, 50], [0.0, 0.3, 0.4], "duty must be strictly increasing"),
    ([0, 50, 100], [0.0, 0.5, 0.4], "force must not decrease"),
    ([-1, 50], [0.0, 0.5], "outside 0..100"),
    ([0, 101], [0.0, 0.5], "outside 0..100"),
    ([0, 100], [0.0, 1.2], "outside 0..1"),
    ([0, 100], [-0.1, 0.5], "outside 0..1"),
    ([0, 100], [0.3, 0.3], "never rises"),
    ([0, float("nan")], [0.0, 0.5], "not finite"),
    ([0, True], [0.0, 0.5], "not a number"),
    ([0, "50"], [0.0, 0.5], "not a number"),
])
def test_table_validation(duty: list[Any], force: list[Any], words: str) -> None:
    with pytest.raises(ValveCurveError, match=words):
        TableCurve(duty, force, valve=3)
    with pytest.raises(ValveCurveError, match="valve 3"):
        TableCurve(duty, force, valve=3)


def test_valve_curves_default_and_replace() -> None:
    curves = ValveCurves()
    assert curves.valves == 48 and curves.describe() == ["eq21"] * 48
    before = curves.curves
    curves.set_table(7, [0, 30, 100], [0.0, 0.1, 0.9])
    assert curves.curves is not before  # replaced whole: a tick sees old or new, never a mix
    assert curves.describe()[7] == "table" and curves.describe().count("eq21") == 47
    assert curves.curve(7).duty(0.5) == pytest.approx(30 + 70 * 0.4 / 0.8)
    assert curves.curve(6).duty(0.5) == pytest.approx(eq21(0.5))
    curves.reset(7)
    assert curves.describe() == ["eq21"] * 48
    with pytest.raises(ValveCurveError, match="valve 48"):
        curves.set_table(48, [0, 100], [0, 1])


def test_file_round_trip(tmp_path: Path) -> None:
    curves = ValveCurves()
    curves.set_table(0, [0, 25, 50, 100], [0.0, 0.0, 0.5, 0.95])
    curves.set_table(47, [20, 100], [0.0, 0.7])
    path = tmp_path / "valves.json"
    curves.save(path)
    data = json.loads(path.read_text())
    assert data["version"] == 1 and [row["valve"] for row in data["valves"]] == list(range(48))
    back = ValveCurves.load(path)
    assert back.describe() == ["table"] * 48  # every valve is in the file (Eq. (20) sampled)
    for valve in (0, 47):
        a, b = curves.tables()[valve], back.tables()[valve]
        assert (a.duty_points, a.force_points) == (b.duty_points, b.force_points)
    for f in (0.0, 0.2, 0.5, 0.85):  # an Eq. (21) valve survives as its sampled table
        assert back.curve(5).duty(f) == pytest.approx(eq21(f), abs=0.05)


def test_file_may_list_some_valves(tmp_path: Path) -> None:
    path = tmp_path / "some.json"
    path.write_text(json.dumps({"version": 1, "valves": [{"valve": 3, "duty": [0, 100], "force": [0, 1]}]}))
    curves = ValveCurves.load(path)
    assert curves.describe()[3] == "table" and curves.describe().count("eq21") == 47


def _row(valve: object, duty: object = (0, 100), force: object = (0, 1)) -> dict[str, object]:
    return {"valve": valve,
            "duty": list(duty) if isinstance(duty, tuple) else duty,
            "force": list(force) if isinstance(force, tuple) else force}


@pytest.mark.parametrize(("data", "words"), [
    ([], "JSON object"),
    ({"valves": []}, "unsupported version None"),
    ({"version": 2, "valves": []}, "unsupported version 2"),
    ({"version": 1}, "'valves' must be a list"),
    ({"version": 1, "valves": [5]}, r"valves\[0\] is not an object"),
    ({"version": 1, "valves": [_row(48)]}, r"'valve' must be an integer 0..47, got 48"),
    ({"version": 1, "valves": [_row("1")]}, "'valve' must be an integer"),
    ({"version": 1, "valves": [_row(2), _row(2)]}, "valve 2: listed twice"),
    ({"version": 1, "valves": [_row(9, duty="0,100")]}, "valve 9: 'duty' and 'force' must be lists"),
    ({"version": 1, "valves": [_row(7, (0, 50, 100), (0, 0.6, 0.5))]},
     r"valve 7: force must not decrease with duty: force\[2\]"),
    ({"version": 1, "valves": [_row(11, (0, 100, 120), (0, 0.5, 0.6))]}, r"valve 11: duty\[2\] = 120"),
])
def test_bad_files_name_the_valve_and_the_fault(tmp_path: Path, data: object, words: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValveCurveError, match=words) as info:
        ValveCurves.load(path)
    assert str(info.value).startswith(str(path))
    assert "\n" not in str(info.value)  # one clear line


def test_unreadable_and_invalid_json(tmp_path: Path) -> None:
    with pytest.raises(ValveCurveError, match="cannot read"):
        ValveCurves.load(tmp_path / "missing.json")
    path = tmp_path / "broken.json"
    path.write_text('{"version": 1,\n "valves": [')
    with pytest.raises(ValveCurveError, match="not valid JSON"):
        ValveCurves.load(path)
    assert issubclass(ValveCurveError, ValueError)
