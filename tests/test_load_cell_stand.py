"""Valve-curve calibration through the HAL with a load cell (llc/load_cell_stand.py), against a
fake backend whose 'cylinder' fills each chamber toward supply while its valve is energized."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Self

import pytest

from config import load_config
from config.schema import Robot3Config
from hal.null import NullHal
from llc.clock import VirtualClock
from llc.control.valve_curve import TableCurve, ValveCurves
from llc.load_cell_stand import LoadCellStand, StandError

CELL = 41  # wired in place of R3's last strain gage for the session
SETS = [f"calibration.load_cell_channel={CELL}", "calibration.load_cell_newtons_per_count=1.0",
        "calibration.load_cell_offset_counts=2048", "calibration.settle_periods=30",
        "calibration.average_periods=20"]
CFG = load_config(None, SETS)
JOINT = "L2.ctf"


class FakeCylinderHal(NullHal):
    """One joint's cylinder on a fixture: each chamber's pressure (fraction of supply) moves
    toward 1 while its valve is energized and toward 0 while not (time constant `tau_ticks`,
    60 ms), so the steady mean pressure is the energized fraction of the period; the load
    cell's amplifier low-passes at 10 Hz (as such amplifiers do: the stand samples it once per
    frame, at one phase of the PWM ripple) and reads (p_ext A_ext - p_flex A_flex) P /
    newtons_per_count + offset, 12-bit. Every other channel reads mid-scale. Records every
    mask written."""

    name = "fake-cylinder"

    def __init__(self, cfg: Robot3Config, joint: str, tau_ticks: float = 480.0,
                 amplifier_tau_ticks: float = 127.0) -> None:
        super().__init__(cfg.robot.adc.channels, cfg.robot.adc.bits, cfg.robot.valves)
        jc = next(j for j in cfg.robot.joints if j.name == joint)
        self.ext_bit, self.flex_bit = 1 << jc.extensor_valve, 1 << jc.flexor_valve
        p = cfg.sim.pneumatics.supply_pa
        self.f_ext, self.f_flex = p * jc.cylinder.extensor_area_m2, p * jc.cylinder.flexor_area_m2
        cal = cfg.calibration
        self.scale, self.offset = cal.load_cell_newtons_per_count, cal.load_cell_offset_counts
        self.alpha = 1.0 / tau_ticks
        self.beta = 1.0 / amplifier_tau_ticks
        self.p_ext = self.p_flex = self.cell = 0.0
        self.masks: list[int] = []

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Self:
        return cls(cfg, JOINT)

    def _do_write(self, tick: int, mask: int) -> None:
        self.masks.append(mask)
        a = self.alpha
        self.p_ext += a * ((1.0 if mask & self.ext_bit else 0.0) - self.p_ext)
        self.p_flex += a * ((1.0 if mask & self.flex_bit else 0.0) - self.p_flex)
        self.cell += self.beta * (self.p_ext * self.f_ext - self.p_flex * self.f_flex - self.cell)

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        cell = round(self.offset + self.cell / self.scale)
        for ch in channels:
            out[ch] = max(0, min(4095, cell)) if ch == CELL else 2048


def _stand(cfg: Robot3Config = CFG) -> tuple[LoadCellStand, FakeCylinderHal]:
    hal = FakeCylinderHal(cfg, JOINT)
    clock = VirtualClock(cfg.llc.tick_hz)
    hal.open(clock)
    clock.start()
    return LoadCellStand(cfg, hal, clock), hal


def test_both_valves_curves_come_out_of_the_load_cell() -> None:
    stand, hal = _stand()
    duties = [0.0, 20.0, 40.0, 60.0, 80.0, 100.0]
    got = stand.measure(JOINT, duties)
    # the fake's steady pressure is the energized fraction: F/F_max = duty within a count or two
    assert got.extensor == pytest.approx([d / 100 for d in duties], abs=0.02)
    assert got.flexor == pytest.approx([d / 100 for d in duties], abs=0.02)
    jc = next(j for j in CFG.robot.joints if j.name == JOINT)
    assert (got.extensor_valve, got.flexor_valve) == (jc.extensor_valve, jc.flexor_valve)
    # only the measured joint's valves were ever energized, and it ends with everything off
    allowed = hal.ext_bit | hal.flex_bit
    assert all(m & ~allowed == 0 for m in hal.masks)
    assert any(m & hal.ext_bit for m in hal.masks) and any(m & hal.flex_bit for m in hal.masks)
    assert hal.masks[-1] == 0


def test_the_stand_refuses_what_it_cannot_measure() -> None:
    with pytest.raises(StandError, match="load_cell_channel is not set"):
        _stand(load_config())
    with pytest.raises(StandError, match="outside the ADC"):
        _stand(load_config(None, ["calibration.load_cell_channel=99"]))
    stand, _ = _stand()
    with pytest.raises(StandError, match=r"no joint 'L9\.ctf'"):
        stand.measure("L9.ctf", [0.0, 50.0])
    with pytest.raises(StandError, match="ascending"):
        stand.measure(JOINT, [50.0, 10.0])


def test_the_cli_merges_one_joints_tables_into_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    from hal import registry
    from tools.cli import main

    monkeypatch.setattr(registry, "backend_class", lambda name: FakeCylinderHal)
    out = tmp_path / "curves.json"
    other = ValveCurves(48)
    other.set_table(0, [0.0, 50.0, 100.0], [0.0, 0.2, 0.9])
    other.save(out)
    sets = [a for s in SETS for a in ("--set", s)]
    sets += ["--set", "calibration.settle_periods=24", "--set", "calibration.average_periods=4"]
    code = main(["calibrate", "valves", "--hal", "fake", "--joint", JOINT, "--out", str(out), "--yes",
                 "--duty-step", "25", "--plot", str(tmp_path / "curves.png"), "--json", *sets])
    assert code == 0, capsys.readouterr().err
    report = json.loads(capsys.readouterr().out)
    assert report["joint"] == JOINT and report["hal"] == "fake"
    assert (tmp_path / "curves.png").stat().st_size > 1000
    merged = ValveCurves.load(out)
    assert merged.curve(0).force(50.0) == pytest.approx(0.2)  # the other valve's table kept
    jc = next(j for j in CFG.robot.joints if j.name == JOINT)
    assert isinstance(merged.curve(jc.extensor_valve), TableCurve)
    assert merged.curve(jc.extensor_valve).force(50.0) == pytest.approx(0.5, abs=0.03)
