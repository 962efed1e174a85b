"""The `canopen` HAL backend on python-can's `virtual` bus against a `canopen.LocalNode` acting
as the CiA 401 I/O module: the SDO configuration it receives, the exact RPDO frame and the
module's 0x6200 after each write, the counts read back from its 0x6401 TPDOs, the refused
8 kHz tick, the safe state on close and on a failed send.

The same tests run on a kernel CAN interface (SocketCAN; a `vcan` is enough: the module is
this process's LocalNode there too) with `ROBOT3_CAN=vcan0 pytest -m hardware
tests/test_canopen_backend.py` (docs/HARDWARE.md); the `socketcan` cases are marked `hardware`,
so the default run deselects them, and they skip when ROBOT3_CAN is not set. The failed-send
test injects its fault through a virtual bus subclass and runs on `virtual` only."""

from __future__ import annotations

import contextlib
import itertools
import os
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any

import can
import canopen
import pytest
from can.interfaces.virtual import VirtualBus
from hypothesis import given, settings
from hypothesis import strategies as st

from config.errors import ConfigError
from config.schema import CanopenConfig
from hal.canopen_backend import CanopenIO, cia401_object_dictionary, max_tick_hz
from hal.errors import HalCapabilityError, HalError
from llc.clock import VirtualClock

VALVES, CHANNELS, BITS, NODE = 48, 42, 12, 5
ALL = (1 << VALVES) - 1
# an SDO the test module answers: its server runs in another thread of this process, which a
# loaded machine may not schedule for a while (the timeout itself is tested with a silent module)
ANSWERED_SDO_S = 2.0
_channels = itertools.count()


def wait_for(cond: Callable[[], bool], timeout: float = 30.0) -> None:
    """Poll `cond` every 1 ms for at most `timeout` s (bus delivery runs in other threads)."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("timed out waiting for the bus")
        time.sleep(0.001)


class FailingBus(VirtualBus):
    """A virtual bus whose sends raise once `fail` is set, recording every attempt."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.fail = False
        self.attempts: list[tuple[int, bytes]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts.append((msg.arbitration_id, bytes(msg.data)))
        if self.fail:
            raise can.CanOperationError("Transmit buffer full")
        super().send(msg, timeout)


@dataclass
class Module:
    """canopen's LocalNode as the I/O module, its PDOs mapped by hand to the CiA 401 layout."""

    node: Any  # canopen.LocalNode (its sdo/pdo containers are typed as unions)
    network: canopen.Network
    answer_sync: bool = True

    def outputs(self) -> list[int]:
        return [int(self.node.sdo[0x6200][k].raw) for k in range(1, 7)]

    def set_input(self, channel: int, value: int) -> None:
        self.node.sdo[0x6401][channel + 1].raw = value


@dataclass(frozen=True)
class BusKind:
    """Where a rig's bus lives: python-can's `interface`, and a fixed channel (a kernel CAN
    interface, shared by every rig) or None (a fresh virtual channel per rig)."""

    interface: str
    fixed_channel: str | None = None

    def channel(self) -> str:
        return self.fixed_channel or f"robot3-canopen-{next(_channels)}"


VIRTUAL = BusKind("virtual")


SOCKETCAN = BusKind("socketcan", os.environ.get("ROBOT3_CAN") or None)


@pytest.fixture(params=[pytest.param(VIRTUAL, id="virtual"),
                        pytest.param(SOCKETCAN, id="socketcan", marks=pytest.mark.hardware)])
def bus(request: pytest.FixtureRequest) -> BusKind:
    kind: BusKind = request.param
    if kind.interface != "virtual" and kind.fixed_channel is None:
        pytest.skip("set ROBOT3_CAN (e.g. vcan0) to run the canopen tests on SocketCAN (docs/HARDWARE.md)")
    return kind


def start_module(channel: str, interface: str = "virtual") -> Module:
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.02
    node: Any = canopen.LocalNode(NODE, cia401_object_dictionary(VALVES, CHANNELS))
    network.add_node(node)
    network.connect(interface=interface, channel=channel, receive_own_messages=False)
    module = Module(node, network)
    rpdo = node.rpdo.map[1]
    rpdo.clear()
    for k in range(1, 7):
        rpdo.add_variable(0x6200, k)
    rpdo.cob_id, rpdo.enabled = 0x200 + NODE, True

    def apply(pdo: Any) -> None:  # the module drives its outputs from the received RPDO
        for var in pdo:
            node.sdo[0x6200][var.subindex].raw = var.raw

    rpdo.add_callback(apply)
    rpdo.subscribe()
    tpdos = []
    for i in range(11):
        tpdo = node.tpdo.map[i + 1]
        tpdo.clear()
        for ch in range(4 * i, min(4 * i + 4, CHANNELS)):
            tpdo.add_variable(0x6401, ch + 1)
        # predefined set for TPDO1..4, then the next node-IDs (the backend's documented default)
        tpdo.cob_id = 0x180 + 0x100 * (i % 4) + NODE + i // 4
        tpdos.append(tpdo)

    def on_sync(can_id: int, data: bytearray, timestamp: float) -> None:
        if not module.answer_sync:
            return
        for tpdo in tpdos:  # transmission type 1: every TPDO on every SYNC
            for var in tpdo:
                var.raw = node.sdo[0x6401][var.subindex].raw
            tpdo.transmit()

    network.subscribe(0x80, on_sync)
    return module


@contextlib.contextmanager
def rig(cfg: CanopenConfig | None = None, bus_cls: type[can.BusABC] | None = None, module: bool = True,
        kind: BusKind = VIRTUAL) -> Iterator[tuple[CanopenIO, Module | None, can.BusABC, list[can.BusABC]]]:
    """A channel (`kind`) with the module, a spy bus and the backend (not yet open); `bus_cls`:
    the backend's bus class on a virtual channel (fault injection)."""
    channel = kind.channel()
    mod = start_module(channel, kind.interface) if module else None
    spy = can.Bus(interface=kind.interface, channel=channel)
    made: list[can.BusABC] = []

    def factory(c: CanopenConfig) -> can.BusABC:
        made.append(bus_cls(channel=channel) if bus_cls is not None else
                    can.Bus(interface=kind.interface, channel=channel))
        return made[-1]

    hal: CanopenIO | None = None
    try:
        hal = CanopenIO(cfg or CanopenConfig(node_id=NODE, sdo_timeout_s=ANSWERED_SDO_S), CHANNELS, VALVES,
                        BITS, bus_factory=factory)
        yield hal, mod, spy, made
    finally:
        if hal is not None:
            hal.close()
        if mod is not None:
            mod.network.disconnect()
        spy.shutdown()


def frames(spy: can.BusABC, until: Callable[[can.Message], bool], timeout: float = 30.0) -> list[can.Message]:
    """The spy's frames up to and including the first that satisfies `until`."""
    got: list[can.Message] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = spy.recv(timeout=0.001)
        if msg is not None:
            got.append(msg)
            if until(msg):
                return got
    raise AssertionError(f"timed out; saw {[hex(m.arbitration_id) for m in got]}")


def is_rpdo(msg: can.Message) -> bool:
    return bool(msg.arbitration_id == 0x200 + NODE)


def test_open_configures_the_module_by_sdo_starts_it_and_writes_outputs_zero(bus: BusKind) -> None:
    with rig(kind=bus) as (hal, mod, spy, _):
        assert mod is not None
        mod.node.sdo[0x6200][3].raw = 0x5A  # a stale output the open must clear
        hal.open(VirtualClock(250))
        store = mod.node.data_store
        assert store[0x1400][1] == struct.pack("<L", 0x40000000 | 0x200 + NODE)  # valid, no RTR
        assert store[0x1400][2] == bytes([255])  # asynchronous: applied on receipt
        assert store[0x1600][0] == bytes([6])
        assert [store[0x1600][k] for k in range(1, 7)] == [struct.pack("<L", 0x62000008 | k << 8)
                                                           for k in range(1, 7)]
        for i in range(11):  # TPDO i+1: COB-ID, synchronous (type 1), 0x6401 entries of 16 bits
            cob = 0x180 + 0x100 * (i % 4) + NODE + i // 4
            assert store[0x1800 + i][1] == struct.pack("<L", 0x40000000 | cob)
            assert store[0x1800 + i][2] == bytes([1])
            subs = range(4 * i + 1, min(4 * i + 4, CHANNELS) + 1)
            assert store[0x1A00 + i][0] == bytes([len(subs)])
            assert [store[0x1A00 + i][j + 1] for j in range(len(subs))] == [
                struct.pack("<L", 0x64010010 | s << 8) for s in subs]
        assert [store[0x6206][k] for k in range(1, 7)] == [b"\xff"] * 6
        assert [store[0x6207][k] for k in range(1, 7)] == [b"\x00"] * 6
        assert store[0x1016][1] == struct.pack("<L", 127 << 16 | 150)  # master 127, 3 x 50 ms
        wait_for(lambda: mod.node.nmt.state == "OPERATIONAL")
        seen = frames(spy, is_rpdo)
        (out,) = [m for m in seen if is_rpdo(m)]  # exactly one RPDO so far: the safe state
        assert bytes(out.data) == bytes(6)
        wait_for(lambda: mod.outputs() == [0] * 6)
        heartbeat = frames(spy, lambda m: m.arbitration_id == 0x700 + 127)[-1]
        assert bytes(heartbeat.data) == b"\x05"
        caps = hal.capabilities
        assert caps.has_hardware_safe_state and caps.digital_outputs == 48 and caps.analog_channels == 42


def test_writes_reach_the_modules_0x6200_byte_for_byte(bus: BusKind) -> None:
    with rig(kind=bus) as (hal, mod, spy, _):
        assert mod is not None
        hal.open(VirtualClock(250))
        frames(spy, is_rpdo)  # the open's safe state
        tick = itertools.count(1)
        last = [0]

        @settings(max_examples=20, deadline=None)
        @given(st.one_of(st.integers(0, ALL), st.sampled_from([0, ALL, 1, 1 << 47, 0x0102030405060708])))
        def check(mask: int) -> None:
            sent = hal.tx_rpdos
            hal.write_outputs(next(tick), mask)
            expected = list((mask & ALL).to_bytes(6, "little"))  # bit i of byte k = valve 8k + i
            if mask & ALL != last[0]:
                msg = frames(spy, is_rpdo)[-1]
                assert msg.dlc == 6 and not msg.is_extended_id and list(msg.data) == expected
                assert hal.tx_rpdos == sent + 1
            else:
                assert hal.tx_rpdos == sent  # unchanged: no frame
            last[0] = mask & ALL
            wait_for(lambda: mod.outputs() == expected)

        check()


def test_the_rpdo_frame_exactly(bus: BusKind) -> None:
    with rig(kind=bus) as (hal, _, spy, _made):
        hal.open(VirtualClock(250))
        frames(spy, is_rpdo)
        hal.write_outputs(1, 1 | 1 << 9 | 1 << 47)
        msg = frames(spy, is_rpdo)[-1]
        assert (msg.arbitration_id, msg.dlc, bytes(msg.data)) == (0x205, 6, b"\x01\x02\x00\x00\x00\x80")
        hal.write_outputs(2, 1 | 1 << 9 | 1 << 47)
        hal.safe_state()  # a safe-state write always goes out, even unchanged twice
        hal.safe_state()
        assert [bytes(m.data) for m in frames(spy, is_rpdo)] == [bytes(6)]
        assert [bytes(m.data) for m in frames(spy, is_rpdo)] == [bytes(6)]
        assert hal.tx_rpdos == 4


def _sync_and_read(hal: CanopenIO, tick: int) -> list[int]:
    out = [-1] * CHANNELS
    before = hal.rx_pdos
    hal.read_channels(tick, [], out)  # sends the SYNC the module answers
    wait_for(lambda: hal.rx_pdos >= before + 11)
    hal.read_channels(tick + 1, range(CHANNELS), out)
    return out


def test_the_modules_tpdos_become_left_justified_counts(bus: BusKind) -> None:
    with rig(kind=bus) as (hal, mod, _, _made):
        assert mod is not None
        hal.open(VirtualClock(250))
        values = [(c * 1543) % 65536 - 32768 for c in range(CHANNELS)]  # INTEGER16 as sent
        values[0], values[1], values[41] = 0x7FF0, -16, 0x0010
        for c, v in enumerate(values):
            mod.set_input(c, v)
        out = _sync_and_read(hal, 1)
        assert out == [(v & 0xFFFF) >> 4 for v in values]  # 16 bits unsigned, 12 significant
        assert out[0] == 2047 and out[1] == 4095 and out[41] == 1
        mod.set_input(7, 0x1230)
        assert _sync_and_read(hal, 3)[7] == 0x123


def test_signed_modules_clip_negative_values_to_zero(bus: BusKind) -> None:
    cfg = CanopenConfig(node_id=NODE, analog_signed=True, analog_shift=3, sdo_timeout_s=ANSWERED_SDO_S)
    with rig(cfg, kind=bus) as (hal, mod, _, _made):
        assert mod is not None
        hal.open(VirtualClock(250))
        for c, v in enumerate([0x7FFF, -1, -32768, 8, 0x4000]):
            mod.set_input(c, v)
        assert _sync_and_read(hal, 1)[:5] == [4095, 0, 0, 1, 2048]


def test_the_8khz_tick_is_refused_naming_can_and_the_limit_follows_the_bit_rate() -> None:
    hal = CanopenIO(CanopenConfig(), CHANNELS, VALVES, BITS)
    # per tick: RPDO 6 bytes (115 bits) + SYNC (55) + 10 TPDOs of 8 bytes (135) + one of 4 (95)
    cycle = 115 + 55 + 10 * 135 + 95
    assert hal.capabilities.max_tick_hz == 500_000 // cycle == 309
    assert max_tick_hz(CanopenConfig(bitrate=500_000), CHANNELS, VALVES) == 250_000 // cycle == 154
    with pytest.raises(HalCapabilityError, match=r"canopen: tick_hz 8000 exceeds this backend's "
                       r"maximum 309: CAN at 1000000 bit/s .*reduced-rate"):
        hal.check(8000, 1, False)
    hal.check(309, 42, True)
    cyclic = CanopenIO(CanopenConfig(sync_period_s=0.01), CHANNELS, VALVES, BITS)
    assert cyclic.capabilities.max_tick_hz == int((500_000 - (55 + 1445) / 0.01) // 115)
    assert not cyclic.capabilities.samples_all_channels_each_tick
    with pytest.raises(HalCapabilityError, match="continuous pulse scheme"):
        cyclic.check(100, 1, True)  # other refusals keep the base class's message


def test_close_writes_zero_stops_sync_and_leaves_operational(bus: BusKind) -> None:
    cfg = CanopenConfig(node_id=NODE, sync_period_s=0.004, sdo_timeout_s=ANSWERED_SDO_S)
    with rig(cfg, kind=bus) as (hal, mod, spy, _made):
        assert mod is not None
        hal.open(VirtualClock(250))
        hal.write_outputs(1, 0b1011)
        wait_for(lambda: mod.outputs()[0] == 0b1011)
        frames(spy, lambda m: m.arbitration_id == 0x80)  # SYNC is running
        wait_for(lambda: hal.rx_pdos >= 22)  # and the module answers it
        hal.close()
        closed = time.time()
        assert not hal.is_open
        wait_for(lambda: mod.outputs() == [0] * 6 and mod.node.nmt.state == "PRE-OPERATIONAL")
        seen = frames(spy, lambda m: m.arbitration_id == 0 and bytes(m.data) == bytes([0x80, NODE]))
        assert [bytes(m.data) for m in seen if is_rpdo(m)][-1] == bytes(6)  # zero before NMT
        # absence of SYNC: watch the bus for 10 SYNC periods after close returned
        end = time.monotonic() + 0.04
        while time.monotonic() < end:
            msg = spy.recv(timeout=0.001)
            assert msg is None or msg.arbitration_id != 0x80 or msg.timestamp <= closed
        hal.close()  # twice is fine


def test_a_failed_send_is_one_hal_error_and_the_safe_state_is_attempted() -> None:
    with rig(bus_cls=FailingBus) as (hal, _mod, _spy, made):
        hal.open(VirtualClock(250))
        bus = made[0]
        assert isinstance(bus, FailingBus)
        hal.write_outputs(1, 0b11)
        bus.fail = True
        with pytest.raises(HalError, match="canopen: write at tick 2 failed: Transmit buffer full"):
            hal.write_outputs(2, 0b111)
        rpdos = [data for cob, data in bus.attempts if cob == 0x205]
        assert rpdos[-2:] == [b"\x07" + bytes(5), bytes(6)] and hal.last_mask == 0
        with pytest.raises(HalError, match="canopen: read at tick 3 failed"):
            hal.read_channels(3, [0], [0] * CHANNELS)  # the per-tick SYNC fails the same way
        bus.fail = False
        hal.write_outputs(4, 0b111)  # the mask was never delivered: it is sent again
        assert bus.attempts[-1] == (0x205, b"\x07" + bytes(5))


def test_a_silent_module_fails_the_read_after_stale_reads(bus: BusKind) -> None:
    cfg = CanopenConfig(node_id=NODE, stale_reads=3, sdo_timeout_s=ANSWERED_SDO_S)
    with rig(cfg, kind=bus) as (hal, mod, _, _made):
        assert mod is not None
        hal.open(VirtualClock(250))
        _sync_and_read(hal, 1)
        mod.answer_sync = False
        out = [0] * CHANNELS
        hal.read_channels(3, [0], out)
        hal.read_channels(4, [0], out)
        with pytest.raises(HalError, match=f"canopen: no TPDO from node {NODE} during the last 3 reads"):
            hal.read_channels(5, [0], out)


def test_no_module_on_the_bus_is_one_clear_open_error(bus: BusKind) -> None:
    with rig(CanopenConfig(node_id=NODE, sdo_timeout_s=0.05), module=False, kind=bus) as (hal, _, _spy, made):
        with pytest.raises(HalError, match=r"canopen: open failed: .*SDO"):
            hal.open(VirtualClock(250))
        assert not hal.is_open and hal.network is None
        assert isinstance(made[0], VirtualBus) and not made[0]._open  # the bus was shut down


def test_without_sdo_setup_nothing_is_written_by_sdo_and_there_is_no_hardware_safe_state(
        bus: BusKind) -> None:
    cfg = CanopenConfig(node_id=NODE, sdo_setup=False, heartbeat_ms=0)
    with rig(cfg, kind=bus) as (hal, mod, spy, _made):
        assert mod is not None
        assert not hal.capabilities.has_hardware_safe_state
        hal.open(VirtualClock(250))
        seen = frames(spy, is_rpdo)
        assert not [m for m in seen if m.arbitration_id == 0x600 + NODE]  # no SDO request
        assert mod.node.data_store == {}
        assert _sync_and_read(hal, 1) == [0] * CHANNELS


def test_configs_the_backend_cannot_run_are_refused_with_one_message() -> None:
    for kwargs, fragment in (({"node_id": 0}, "node_id must be 1..127"),
                             ({"bitrate": 2_000_000}, "bitrate"),
                             ({"sync_period_s": 0.0001}, "sync_period_s"),
                             ({"master_node_id": 1}, "differ from node_id"),
                             ({"close_state": "OPERATIONAL"}, "close_state"),
                             ({"analog_shift": 16}, "analog_shift"),
                             ({"tpdo_cob_ids": (0x185, 0x185)}, "repeat")):
        with pytest.raises(ValueError, match=fragment):
            CanopenConfig(**kwargs)
    with pytest.raises(HalError, match="65 valves do not fit one RPDO"):
        CanopenIO(CanopenConfig(), CHANNELS, 65)
    with pytest.raises(HalError, match="24 exceeds the 16 bits"):
        CanopenIO(CanopenConfig(), CHANNELS, VALVES, 24)
    with pytest.raises(HalError, match="node-ID 128"):
        CanopenIO(CanopenConfig(node_id=126, master_node_id=1), CHANNELS, VALVES)
    with pytest.raises(HalError, match="3 COB-IDs for 11 input TPDOs"):
        CanopenIO(CanopenConfig(tpdo_cob_ids=(0x181, 0x182, 0x183)), CHANNELS, VALVES)
    with pytest.raises(HalError, match="COB-IDs collide"):
        CanopenIO(CanopenConfig(tpdo_cob_ids=(0x201, *range(0x190, 0x19A))), CHANNELS, VALVES)  # RPDO1
    assert replace(CanopenConfig(), node_id=9).node_id == 9


def test_from_config_takes_the_robots_channels_valves_and_bits() -> None:
    from config import load_config

    hal = CanopenIO.from_config(load_config())
    caps = hal.capabilities
    assert (caps.analog_channels, caps.digital_outputs, caps.adc_bits) == (42, 48, 12)
    assert hal.describe()["tpdo_cob_ids"] == [hex(0x180 + 0x100 * (i % 4) + 1 + i // 4) for i in range(11)]
    assert hal.describe()["nmt_state"] is None  # not open


REDUCED_RATE = ["llc.tick_hz=300", "llc.pwm_hz=50", "llc.slots.per_tick=7", "llc.slots.spacing=1"]


def test_the_reduced_rate_configuration_passes_the_check_and_the_llc_runs_at_it() -> None:
    """The industrial path's LLC: 300 Hz ticks, 50 Hz PWM (6 ticks a period: duty in steps of
    1/6), all 42 channels in 6 ticks — accepted by the config and by this backend, and the
    whole LLC + HLC loop runs at it (on the null plant here)."""
    from config import load_config
    from hlc.scenarios import ValveSweepScenario
    from timeline.lockstep import run_lockstep

    cfg = load_config(None, ["llc.hal=canopen", *REDUCED_RATE])
    hal = CanopenIO(cfg.hal.canopen, cfg.robot.adc.channels, cfg.robot.valves, cfg.robot.adc.bits)
    hal.check(cfg.llc.tick_hz, 7, False)  # does not raise
    null = load_config(None, ["llc.hal=null", *REDUCED_RATE])
    result = run_lockstep(null, ValveSweepScenario(null), 2.0, consume=lambda f: None)
    assert result.ticks == 600 and result.hlc.sensors.received == 100
    assert result.llc.session.counters.link_lost == 0 and result.valves_safe_at_end
    with pytest.raises(ConfigError, match=r"tick_hz must be 250\.\.50000"):
        load_config(None, ["llc.tick_hz=200", "llc.pwm_hz=50"])
