"""The one period timeline (timeline/driver.py) and the loop it runs: the HLC computes from
the newest sensor frame, the LLC takes its commands as they arrive, and the loop latency the
LLC measures says so."""

from __future__ import annotations

from config import load_config
from hlc.node import HlcNode
from hlc.scenarios import Command
from protocol import catalog as cat
from protocol.codec import decode_frame, encode
from protocol.freshness import join
from protocol.session import HlcSession, LinkState
from timeline.lockstep import run_lockstep, summary

CFG = load_config(None, ["llc.hal=null"])
N = CFG.llc.ticks_per_period


class Setpoints:
    """A scenario that sends one set-point per period and notes which frame it was given."""

    name = "setpoints"

    def __init__(self) -> None:
        self.seen: list[int | None] = []

    def on_session(self, session: HlcSession) -> None:
        session.submit(cat.Enable(txn=0, joint_mask=(1 << cat.JOINTS) - 1, mode=cat.MODE_POSITION))

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        self.seen.append(None if sensor is None else sensor.tick // N)
        return [cat.JointSetpoints(position=(2048,) * cat.JOINTS)]


def _sensor(period: int, seq: int) -> tuple:
    frame = cat.SensorFrame(tick=period * N, counts=(2048,) * cat.CHANNELS)
    wire = encode(frame, seq, 8, 0)
    return decode_frame(wire), frame


def test_the_hlc_node_computes_from_the_frame_that_woke_it_and_says_so() -> None:
    scenario = Setpoints()
    node = HlcNode(CFG, scenario, session_id=5)
    session = node.session
    session.state = LinkState.RUNNING  # as after a handshake (the session's own tests cover that)
    for p in range(1, 6):
        out = node.step(p, [_sensor(p, p)])
        assert scenario.seen[-1] == p  # the frame that arrived for this step, not the one before
        [setpoints] = [o for o in out if isinstance(o.message, cat.JointSetpoints)]
        assert join(setpoints.credit, setpoints.ack) == p % 256  # ... and the command names it


def test_in_lockstep_every_command_is_taken_one_or_two_periods_after_its_frame() -> None:
    scenario = Setpoints()
    result = run_lockstep(CFG, scenario, 3.0, consume=lambda f: None)
    s = summary(result)
    node = result.llc.node
    assert s["stale_commands"] == 0 and s["watchdog_trips"] == 0
    ages = {int(age): count for age, count in s["command_ages"].items()}
    assert set(ages) <= {1, 2} and sum(ages.values()) >= 3 * CFG.llc.pwm_hz - 20
    # at 115200 bps the commands of frame p land in period p + 1: taken there, as they arrive
    assert ages.get(1, 0) > 0.9 * sum(ages.values()) and node.arrivals_taken >= ages[1]
    # from the frame's last sample to the take: the uplink and the downlink's line time, under 16 ms
    assert s["loop_latency_p99_ms"] is not None and s["loop_latency_p99_ms"] <= 16.0
    assert s["loop_latency_p50_ms"] >= 10.1  # the 74 + 43 bytes at 11.52 bytes/ms take 10.2 ms
