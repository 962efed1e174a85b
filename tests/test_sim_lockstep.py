"""`robot3 sim --speed max`: LLC, HLC, emulated line and plant in lockstep (tools/sim_lockstep.py)."""

from __future__ import annotations

from config import load_config
from hlc.scenarios import OpenLoopScenario, SweepScenario
from llc.dutyfile import DutyRow
from llc.frames import FrameRecord
from tools.sim_lockstep import run_lockstep, summary


class Masks:
    def __init__(self) -> None:
        self.frames: list[list[int]] = []

    def __call__(self, frame: FrameRecord) -> None:
        self.frames.append(list(frame.valve_mask))


def test_a_lockstep_run_is_reproducible_to_the_byte() -> None:
    cfg = load_config(None, ["llc.hal=bench"])
    runs = []
    for _ in range(2):
        masks = Masks()
        result = run_lockstep(cfg, SweepScenario(cfg), 1.0, consume=masks)
        s = summary(result)
        s.pop("wall_seconds")
        s.pop("realtime_factor")
        runs.append((s, masks.frames))
    assert runs[0] == runs[1]
    s = runs[0][0]
    assert s["sensor_frames_received"] == s["sensor_frames_sent"] == 80
    assert s["llc_handshakes"] == s["hlc_handshakes"] == 1 and s["watchdog_trips"] == 0
    assert s["transactions_ok"] == 1  # the ENABLE of every joint


def test_duties_commanded_by_the_hlc_reach_the_valves_exactly() -> None:
    cfg = load_config(None, ["llc.hal=null"])
    masks = Masks()
    scenario = OpenLoopScenario(cfg, [DutyRow(0, (37,) * cfg.robot.valves)])
    result = run_lockstep(cfg, scenario, 1.0, consume=masks)
    assert result.valves_safe_at_end
    late = [m for frame in masks.frames[-40:] for m in frame]  # long after the handshake
    for valve in range(cfg.robot.valves):
        energized = sum(m >> valve & 1 for m in late)
        assert abs(energized - 40 * 37) <= 37, (valve, energized)  # 37 % of every period
    first = [m for m in masks.frames[0]]
    assert not any(first)  # nothing moves before the session opens and the ENABLE is done
