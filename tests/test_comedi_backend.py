"""The `comedi` HAL backend against a fake comedilib that models a card (an AI subdevice whose
channels return programmable counts, 8255-style DIO subdevices of 24 lines) and decodes every
instruction list it is handed: the exact instructions of every read and write, the open's
checks and line configuration, the safe state on open, close and every error."""

from __future__ import annotations

import ctypes
import dataclasses
import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from config import load_config
from config.schema import ComediConfig
from hal.comedi_backend import (
    AREF_DIFF,
    AREF_GROUND,
    COMEDI_OUTPUT,
    COMEDI_SUBD_AI,
    COMEDI_SUBD_DIO,
    COMEDI_SUBD_DO,
    INSN_BITS,
    INSN_CONFIG,
    INSN_CONFIG_DIO_OUTPUT,
    INSN_READ,
    INSN_WRITE,
    ComediInsn,
    ComediInsnlist,
    ComediIO,
    Comedilib,
    cr_pack,
)
from hal.errors import HalCapabilityError, HalError, HalUnavailableError
from llc.clock import VirtualClock

VALVES = 48
ALL = (1 << VALVES) - 1
LOW24 = (1 << 24) - 1
HANDLE = 0x5EED
AI, DIO_A, DIO_B = 0, 2, 3  # the fake card's subdevice indices (1 is an AO, as on real cards)


@dataclasses.dataclass
class Insn:
    """One decoded struct comedi_insn."""

    insn: int
    n: int
    subdev: int
    chan: int
    rng: int
    aref: int
    data: list[int]


@dataclasses.dataclass
class Subdev:
    kind: int
    n_channels: int
    maxdata: int = 0
    n_ranges: int = 1
    lines: int = 0  # DIO: the output latches
    outputs: int = 0  # DIO: the lines configured as outputs


class FakeComedi:
    """A stand-in for `Comedilib`: the same attribute names, a card behind them, every call
    recorded as (name, *args) with insnlists decoded into `Insn`s."""

    def __init__(self, subdevs: list[Subdev] | None = None, present: bool = True,
                 channel_ranges: dict[int, int] | None = None) -> None:
        self.subdevs = subdevs if subdevs is not None else card()
        self.channel_ranges = channel_ranges or {}  # AI channel -> its own number of ranges
        self.present = present
        self.counts: dict[int, int] = {}  # AI channel -> the count it reads
        self.calls: list[tuple[Any, ...]] = []
        self.lists: list[list[Insn]] = []  # every comedi_do_insnlist's instructions
        self.list_addresses: list[int] = []
        self.fail_lists: set[int] = set()  # indices into `lists` that return -1
        self.partial_lists: dict[int, int] = {}  # index -> instructions "executed"
        self.errno = 0

    def _fail(self, errno: int) -> int:
        self.errno = errno
        return -1

    def _sub(self, dev: int, subdev: int) -> Subdev | None:
        assert dev == HANDLE
        return self.subdevs[subdev] if 0 <= subdev < len(self.subdevs) else None

    def comedi_open(self, path: bytes) -> int | None:
        self.calls.append(("comedi_open", path))
        if not self.present:
            self.errno = 2
            return None
        return HANDLE

    def comedi_close(self, dev: int) -> int:
        self.calls.append(("comedi_close", dev))
        return 0

    def comedi_get_n_subdevices(self, dev: int) -> int:
        self.calls.append(("comedi_get_n_subdevices", dev))
        return len(self.subdevs)

    def comedi_find_subdevice_by_type(self, dev: int, kind: int, start: int) -> int:
        self.calls.append(("comedi_find_subdevice_by_type", dev, kind, start))
        for i in range(start, len(self.subdevs)):
            if self.subdevs[i].kind == kind:
                return i
        return self._fail(19)

    def comedi_get_subdevice_type(self, dev: int, subdev: int) -> int:
        self.calls.append(("comedi_get_subdevice_type", dev, subdev))
        s = self._sub(dev, subdev)
        return s.kind if s is not None else self._fail(19)

    def comedi_get_n_channels(self, dev: int, subdev: int) -> int:
        self.calls.append(("comedi_get_n_channels", dev, subdev))
        s = self._sub(dev, subdev)
        return s.n_channels if s is not None else self._fail(19)

    def comedi_get_maxdata(self, dev: int, subdev: int, chan: int) -> int:
        self.calls.append(("comedi_get_maxdata", dev, subdev, chan))
        s = self._sub(dev, subdev)
        return s.maxdata if s is not None and chan < s.n_channels else 0

    def comedi_get_n_ranges(self, dev: int, subdev: int, chan: int) -> int:
        self.calls.append(("comedi_get_n_ranges", dev, subdev, chan))
        s = self._sub(dev, subdev)
        if s is None:
            return self._fail(19)
        return self.channel_ranges.get(chan, s.n_ranges) if s.kind == COMEDI_SUBD_AI else s.n_ranges

    def comedi_dio_config(self, dev: int, subdev: int, chan: int, direction: int) -> int:
        self.calls.append(("comedi_dio_config", dev, subdev, chan, direction))
        s = self._sub(dev, subdev)
        if s is None or s.kind != COMEDI_SUBD_DIO or chan >= s.n_channels:
            return self._fail(22)
        s.outputs |= 1 << chan
        s.lines &= ~(0xFF << (chan // 8 * 8))  # an 8255 mode write clears the port's latch
        return 0

    def comedi_do_insnlist(self, dev: int, ptr: Any) -> int:
        assert dev == HANDLE
        assert isinstance(ptr, ctypes._Pointer) and isinstance(ptr.contents, ComediInsnlist)
        lst = ptr.contents
        insns: list[Insn] = []
        for i in range(lst.n_insns):
            raw: ComediInsn = lst.insns[i]
            assert list(raw.unused) == [0, 0, 0]
            cs = raw.chanspec
            insns.append(Insn(raw.insn, raw.n, raw.subdev, cs & 0xFFFF, (cs >> 16) & 0xFF, (cs >> 24) & 0x3,
                              [raw.data[j] for j in range(raw.n)]))
        index = len(self.lists)
        self.lists.append(insns)
        self.list_addresses.append(ctypes.addressof(lst))
        self.calls.append(("comedi_do_insnlist", dev, index))
        if index in self.fail_lists:
            return self._fail(5)
        executed = self.partial_lists.get(index, len(insns))
        for i in range(executed):
            raw, insn = lst.insns[i], insns[i]
            s = self.subdevs[insn.subdev]
            if insn.insn == INSN_READ:
                assert s.kind == COMEDI_SUBD_AI and insn.n == 1
                raw.data[0] = self.counts.get(insn.chan, 0)
            elif insn.insn == INSN_BITS:
                assert s.kind in (COMEDI_SUBD_DIO, COMEDI_SUBD_DO) and insn.n == 2
                mask, bits = insn.data
                s.lines = (s.lines & ~mask) | (bits & mask)
                raw.data[1] = s.lines  # the kernel returns the lines' state in data[1]
            else:
                raise AssertionError(f"unexpected instruction {insn.insn:#x}")
        return executed

    def comedi_errno(self) -> int:
        return self.errno

    def comedi_strerror(self, errnum: int) -> bytes:
        return {2: b"No such file or directory", 5: b"Input/output error", 19: b"No such device",
                22: b"Invalid argument"}.get(errnum, b"Success")

    # ---- what the tests ask ----
    def named(self, name: str) -> list[tuple[Any, ...]]:
        return [c for c in self.calls if c[0] == name]

    def valve_lines(self) -> int:
        return self.subdevs[DIO_A].lines | self.subdevs[DIO_B].lines << 24


def card(ai_channels: int = 64, maxdata: int = 4095, dio: int = 2) -> list[Subdev]:
    """An AI subdevice, an AO, `dio` 8255 subdevices of 24 lines, a counter."""
    return [Subdev(COMEDI_SUBD_AI, ai_channels, maxdata, n_ranges=4), Subdev(2, 2, 4095),
            *[Subdev(COMEDI_SUBD_DIO, 24) for _ in range(dio)], Subdev(6, 3, 0xFFFF)]


def bits_list(low: int, high: int) -> list[Insn]:
    return [Insn(INSN_BITS, 2, DIO_A, 0, 0, 0, [LOW24, low]),
            Insn(INSN_BITS, 2, DIO_B, 0, 0, 0, [LOW24, high])]


def make(cfg: ComediConfig | None = None, fake: FakeComedi | None = None, channels: int = 42,
         adc_bits: int = 12, slot_groups: tuple[tuple[int, ...], ...] = ()) -> tuple[ComediIO, FakeComedi]:
    fake = fake or FakeComedi()
    hal = ComediIO(cfg or ComediConfig(), channels=channels, valves=VALVES, adc_bits=adc_bits,
                   slot_groups=slot_groups, binding=fake)
    hal.open(VirtualClock(8000))
    return hal, fake


# ---- open ---------------------------------------------------------------------------------
def test_open_checks_the_card_configures_every_valve_line_as_output_and_writes_the_safe_state() -> None:
    hal, fake = make()
    d = HANDLE
    expected = [("comedi_open", b"/dev/comedi0"), ("comedi_get_n_subdevices", d),
                ("comedi_find_subdevice_by_type", d, COMEDI_SUBD_AI, 0),
                ("comedi_get_n_channels", d, AI),
                *[("comedi_get_maxdata", d, AI, ch) for ch in range(42)],
                *[("comedi_get_n_ranges", d, AI, ch) for ch in range(42)],
                ("comedi_find_subdevice_by_type", d, COMEDI_SUBD_DIO, 0), ("comedi_get_n_channels", d, DIO_A),
                ("comedi_find_subdevice_by_type", d, COMEDI_SUBD_DIO, DIO_A + 1),
                ("comedi_get_n_channels", d, DIO_B),
                ("comedi_do_insnlist", d, 0),  # safe values in the latches first
                *[("comedi_dio_config", d, sub, line, COMEDI_OUTPUT) for sub in (DIO_A, DIO_B)
                  for line in range(24)],
                ("comedi_do_insnlist", d, 1)]  # the base class's safe state
    assert fake.calls == expected
    assert fake.lists == [bits_list(0, 0), bits_list(0, 0)]
    assert fake.subdevs[DIO_A].outputs == LOW24 and fake.subdevs[DIO_B].outputs == LOW24
    assert fake.valve_lines() == 0 and hal.is_open and hal.last_mask == 0


def test_explicit_subdevices_are_used_in_the_order_given_and_a_do_subdevice_is_not_configured() -> None:
    subdevs = [*card(dio=1), Subdev(COMEDI_SUBD_DO, 32)]  # AI 0, AO 1, DIO 2, counter 3, DO 4
    cfg = ComediConfig(ai_subdevice=0, dio_subdevices=(4, 2))
    hal, fake = make(cfg, FakeComedi(subdevs))
    assert ("comedi_find_subdevice_by_type", HANDLE, COMEDI_SUBD_AI, 0) not in fake.calls
    assert [c[2:4] for c in fake.named("comedi_dio_config")] == [(2, line) for line in range(16)]
    hal.write_outputs(1, ALL)  # valves 0..31 on DO 4, 32..47 on lines 0..15 of DIO 2
    assert fake.lists[-1] == [Insn(INSN_BITS, 2, 4, 0, 0, 0, [0xFFFFFFFF, 0xFFFFFFFF]),
                              Insn(INSN_BITS, 2, 2, 0, 0, 0, [0xFFFF, 0xFFFF])]
    assert fake.subdevs[2].lines == 0xFFFF  # the spare lines 16..23 untouched
    assert hal.describe()["dio"] == [{"subdevice": 4, "lines": 32, "first_valve": 0},
                                     {"subdevice": 2, "lines": 16, "first_valve": 32}]


def test_capabilities_come_from_the_card_and_the_documented_estimates() -> None:
    hal = ComediIO(ComediConfig(), channels=42, valves=VALVES, adc_bits=12, binding=FakeComedi())
    assert hal.capabilities.analog_channels == 42  # before open: what the robot needs
    hal.open(VirtualClock(8000))
    caps = hal.capabilities
    assert caps.analog_channels == 64 and caps.digital_outputs == VALVES and caps.adc_bits == 12
    assert caps.max_channels_per_slot == 5  # (62.5 us - 10) / 10 us at 8 kHz
    assert caps.max_tick_hz == 25_000  # a one-channel slot (20 us) in half the period
    assert not caps.samples_all_channels_each_tick and not caps.has_hardware_safe_state
    hal.check(8000, 5, False)
    with pytest.raises(HalCapabilityError, match=r"at most 5 .*one channel takes 20\.0 us.*62\.5 us"):
        hal.check(8000, 6, False)
    with pytest.raises(HalCapabilityError, match="continuous pulse scheme"):
        hal.check(8000, 1, True)
    with pytest.raises(HalCapabilityError, match="exceeds this backend's maximum 25000"):
        hal.check(40_000, 1, False)
    quick = ComediConfig(conversion_us=1.0, call_overhead_us=2.0)
    fast = ComediIO(quick, 4, VALVES, 12, binding=FakeComedi())
    assert fast.capabilities.max_channels_per_slot == 4 and fast.capabilities.samples_all_channels_each_tick
    fast.check(8000, 4, True)


# ---- reads --------------------------------------------------------------------------------
def test_a_three_channel_slot_is_one_insnlist_of_three_reads_with_their_chanspecs() -> None:
    hal, fake = make(ComediConfig(ai_range=2, aref="diff"))
    fake.counts = {7: 123, 0: 4095, 41: 1}
    out = [-1] * 42
    before = len(fake.lists)
    hal.read_channels(3, (7, 0, 41), out)
    (insns,) = fake.lists[before:]
    assert insns == [Insn(INSN_READ, 1, AI, ch, 2, AREF_DIFF, [0]) for ch in (7, 0, 41)]
    assert out[7] == 123 and out[0] == 4095 and out[41] == 1 and out.count(-1) == 39
    fake.counts[7] = 9
    hal.read_channels(4, (7, 0, 41), out)
    assert out[7] == 9 and fake.list_addresses[-1] == fake.list_addresses[-2]  # the same list, reused
    assert hal.samples == 6
    hal.read_channels(5, (), out)  # a slot that samples nothing makes no call
    assert len(fake.lists) == before + 2


def test_the_slot_tables_groups_are_built_at_open_and_the_ground_reference_packs_zero() -> None:
    hal, fake = make(slot_groups=((1, 2), (5,)))
    assert set(hal._plans) == {(1, 2), (5,)}
    hal.read_channels(0, [1, 2], [0] * 42)  # a list is looked up as its tuple
    assert set(hal._plans) == {(1, 2), (5,)}
    assert [(i.chan, i.rng, i.aref) for i in fake.lists[-1]] == [(1, 0, AREF_GROUND), (2, 0, AREF_GROUND)]


def test_channels_outside_the_card_and_oversized_slots_are_refused() -> None:
    hal, _ = make()
    with pytest.raises(HalError, match=r"channel 64 is outside 0\.\.63"):
        hal.read_channels(1, (64,), [0] * 65)
    hal2, _ = make()
    with pytest.raises(HalCapabilityError, match="at most 16 reads a slot"):
        hal2.read_channels(1, tuple(range(17)), [0] * 42)


# ---- writes -------------------------------------------------------------------------------
@given(st.integers(0, ALL), st.booleans())
def test_a_write_is_one_insnlist_of_two_bits_instructions_carrying_the_mask(mask: int,
                                                                           active_low: bool) -> None:
    hal, fake = make(ComediConfig(active_low=active_low))
    hal.write_outputs(1, mask | 1 << 48)  # bits beyond the valves are masked off by the base class
    lines = mask ^ ALL if active_low else mask
    if mask == 0:  # unchanged from the open's safe state: no call
        assert len(fake.lists) == 2
    else:
        assert len(fake.lists) == 3 and fake.lists[-1] == bits_list(lines & LOW24, lines >> 24)
    assert fake.valve_lines() == lines and hal.last_mask == mask


def test_active_low_safe_state_drives_every_line_high() -> None:
    _, fake = make(ComediConfig(active_low=True))
    assert fake.lists == [bits_list(LOW24, LOW24)] * 2 and fake.valve_lines() == ALL


def test_unchanged_masks_make_no_call_but_the_safe_state_always_goes_out() -> None:
    hal, fake = make()
    for tick in range(3):
        hal.write_outputs(tick, 0b110)
    assert len(fake.lists) == 3  # the open's two, then one
    hal.safe_state()
    hal.safe_state()
    assert fake.lists[3:] == [bits_list(0, 0)] * 2
    assert hal.writes == 3


def test_close_writes_the_safe_state_then_closes_the_device() -> None:
    hal, fake = make()
    hal.write_outputs(1, ALL)
    hal.close()
    assert fake.calls[-2:] == [("comedi_do_insnlist", HANDLE, 3), ("comedi_close", HANDLE)]
    assert fake.lists[-1] == bits_list(0, 0) and fake.valve_lines() == 0 and not hal.is_open
    hal.close()  # twice is fine
    assert len(fake.named("comedi_close")) == 1
    hal.safe_state()  # closed: nothing is driven, nothing to do
    with pytest.raises(HalError, match="not open"):
        hal.write_outputs(2, 1)


# ---- errors -------------------------------------------------------------------------------
def test_a_failed_read_raises_one_hal_error_with_comedis_text_after_the_safe_write() -> None:
    hal, fake = make()
    hal.write_outputs(1, 0b101)
    fake.fail_lists = {3}
    with pytest.raises(HalError, match=r"comedi_do_insnlist \(read of channels \[4, 5\]\) failed: "
                                       r"Input/output error") as info:
        hal.read_channels(9, (4, 5), [0] * 42)
    assert type(info.value) is HalError
    assert fake.lists[-1] == bits_list(0, 0) and fake.valve_lines() == 0 and hal.last_mask == 0


def test_a_failed_write_reaches_the_safe_state_and_the_next_write_goes_out() -> None:
    hal, fake = make()
    fake.fail_lists = {2}
    with pytest.raises(HalError, match=r"valve write\) failed: Input/output error"):
        hal.write_outputs(9, 0b11)
    assert len(fake.lists) == 4 and fake.lists[-1] == bits_list(0, 0) and hal.last_mask == 0
    hal.write_outputs(10, 0)  # what the lines hold is known again: 0, written by the safe state
    assert len(fake.lists) == 4


def test_a_list_not_executed_in_full_is_an_error() -> None:
    hal, fake = make()
    fake.partial_lists = {2: 2}
    with pytest.raises(HalError, match=r"executed 2 of 3 INSN_READ"):
        hal.read_channels(1, (0, 1, 2), [0] * 42)
    fake.partial_lists = {4: 1}
    with pytest.raises(HalError, match=r"executed 1 of 2 INSN_BITS"):
        hal.write_outputs(2, 1)


@pytest.mark.parametrize(("fake", "kwargs", "cls", "message"), [
    (FakeComedi(card(maxdata=65535)), {}, HalCapabilityError,
     r"channel 0 gives maxdata 65535 \(65536 counts\) but robot\.adc\.bits is 12 \(4096 counts\)"),
    (FakeComedi(card(ai_channels=32)), {}, HalCapabilityError,
     r"subdevice 0 has 32 channels, robot\.adc\.channels is 42"),
    (FakeComedi(card(dio=1)), {}, HalCapabilityError,
     r"give 24 lines for 48 valves \(subdevices: 2 \(24 lines\)"),
    (FakeComedi([Subdev(2, 2), Subdev(COMEDI_SUBD_DIO, 24)]), {}, HalError, "has no analog input subdevice"),
    (FakeComedi(present=False), {}, HalError, r"/dev/comedi0: comedi_open failed: No such file or directory"),
    (FakeComedi(), {"ai_subdevice": 2}, HalError, "subdevice 2 is not an analog input"),
    (FakeComedi(), {"dio_subdevices": (1,)}, HalError, r"subdevice 1 is not digital I/O or output \(type 2"),
    (FakeComedi(), {"ai_range": 4}, HalCapabilityError, r"ai_range 4 but .* channel 0 has ranges 0\.\.3"),
    (FakeComedi(channel_ranges={17: 1}), {"ai_range": 2}, HalCapabilityError,
     r"ai_range 2 but analog input subdevice 0 channel 17 has ranges 0\.\.0"),
    # comedilib reads past its array for a subdevice beyond the count: refused before any such call
    (FakeComedi(), {"ai_subdevice": 9}, HalError,
     r"has subdevices 0\.\.4, not 9 \(hal\.comedi\.ai_subdevice\)"),
    (FakeComedi(), {"dio_subdevices": (2, 7)}, HalError, r"not 7 \(hal\.comedi\.dio_subdevices\)"),
    (FakeComedi([*card(), Subdev(COMEDI_SUBD_DO, 64)]), {"dio_subdevices": (5,)}, HalCapabilityError,
     r"subdevice 5 has 64 lines; this backend writes at most 32"),
])
def test_a_card_that_does_not_fit_is_refused_with_the_numbers_and_the_device_closed(
        fake: FakeComedi, kwargs: dict[str, Any], cls: type[Exception], message: str) -> None:
    hal = ComediIO(ComediConfig(**kwargs), channels=42, valves=VALVES, adc_bits=12, binding=fake)
    with pytest.raises(cls, match=message):
        hal.open(VirtualClock(8000))
    assert not hal.is_open
    assert len(fake.named("comedi_close")) == (1 if fake.present else 0)
    assert fake.named("comedi_dio_config") == [] and fake.lists == []  # nothing was driven
    n_sub = len(fake.subdevs)
    assert all(c[2] < n_sub for c in fake.named("comedi_get_subdevice_type"))


def test_a_failed_line_configuration_is_one_error_naming_the_line() -> None:
    fake = FakeComedi()
    fake.subdevs[DIO_B].n_channels = 24
    original = fake.comedi_dio_config

    def config(dev: int, subdev: int, chan: int, direction: int) -> int:
        return fake._fail(22) if (subdev, chan) == (DIO_B, 5) else original(dev, subdev, chan, direction)

    fake.comedi_dio_config = config  # type: ignore[method-assign]
    hal = ComediIO(ComediConfig(), 42, VALVES, 12, binding=fake)
    with pytest.raises(HalError, match=r"comedi_dio_config\(subdevice 3, line 5, output\) failed: Invalid"):
        hal.open(VirtualClock(8000))
    assert fake.calls[-1] == ("comedi_close", HANDLE) and not hal.is_open


def test_no_binding_is_a_clear_error() -> None:
    hal = ComediIO(ComediConfig(), 42, VALVES, 12)
    with pytest.raises(HalError, match="no binding"):
        hal.open(VirtualClock(8000))


# ---- config, constants, binding -----------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "fragment"), [
    ({"device": "comedi0"}, "device must be an absolute device path"),
    ({"ai_subdevice": -2}, "ai_subdevice must be an index >= 0 or -1"),
    ({"dio_subdevices": (2, 2)}, "must not repeat a subdevice"),
    ({"dio_subdevices": (-1,)}, r"dio_subdevices must be indices 0\.\.255"),
    ({"ai_subdevice": 3, "dio_subdevices": (3,)}, "ai_subdevice 3 is also listed in dio_subdevices"),
    ({"ai_range": 256}, r"ai_range must be a range index 0\.\.255"),
    ({"aref": "single"}, "aref must be ground, common or diff, got 'single'"),
    ({"active_low": 1}, "active_low must be true or false"),
    ({"conversion_us": 0.0}, "conversion_us must be > 0"),
    ({"call_overhead_us": -1.0}, "call_overhead_us must be 0..10000"),
])
def test_config_validation(kwargs: dict[str, Any], fragment: str) -> None:
    with pytest.raises(ValueError, match=fragment):
        ComediConfig(**kwargs)


def test_config_defaults() -> None:
    assert dataclasses.asdict(ComediConfig()) == {
        "device": "/dev/comedi0", "ai_subdevice": -1, "dio_subdevices": (), "ai_range": 0, "aref": "ground",
        "active_low": False, "conversion_us": 10.0, "call_overhead_us": 10.0}


def test_constants_and_structure_layouts_match_comedi_h() -> None:
    assert (INSN_READ, INSN_WRITE, INSN_BITS, INSN_CONFIG) == (0x04000000, 0x08000001, 0x0C000002, 0x0C000003)
    assert (COMEDI_SUBD_AI, COMEDI_SUBD_DO, COMEDI_SUBD_DIO, INSN_CONFIG_DIO_OUTPUT) == (1, 4, 5, 1)
    assert cr_pack(5, 3, 2) == 2 << 24 | 3 << 16 | 5
    assert cr_pack(0xFFFF, 0x1FF, 7) == 3 << 24 | 0xFF << 16 | 0xFFFF  # range and aref masked
    p = ctypes.sizeof(ctypes.c_void_p)
    assert ComediInsn.data.offset == 8 and ComediInsn.subdev.offset == 8 + p
    assert ComediInsn.unused.offset == 16 + p and ctypes.sizeof(ComediInsn) == 24 + 2 * p  # 40 on LP64
    assert ComediInsnlist.insns.offset == p and ctypes.sizeof(ComediInsnlist) == 2 * p
    header = Path("/usr/include/linux/comedi.h")
    if header.exists():  # the kernel's uapi header, where installed: the same ABI as comedilib's
        text = header.read_text()
        for name, value in (("INSN_MASK_WRITE", 0x08000000), ("INSN_MASK_READ", 0x04000000),
                            ("AREF_GROUND", 0), ("AREF_COMMON", 1), ("AREF_DIFF", 2)):
            match = re.search(rf"#define\s+{name}\s+(0x[0-9a-fA-F]+|\d+)", text)
            assert match is not None and int(match.group(1), 0) == value, name
        assert "unsigned int insn;\n\tunsigned int n;\n\tunsigned int *data;" in text


def test_the_binding_sets_every_prototype_and_a_missing_library_is_one_clear_error() -> None:
    lib = SimpleNamespace(**{name: SimpleNamespace() for name in Comedilib.PROTOTYPES})
    binding = Comedilib(lib)
    for name, (restype, argtypes) in Comedilib.PROTOTYPES.items():
        fn = getattr(binding, name)
        assert fn.restype is restype and fn.argtypes == list(argtypes)
    assert Comedilib.PROTOTYPES["comedi_do_insnlist"][1][1] is ctypes.POINTER(ComediInsnlist)
    with pytest.raises(HalUnavailableError, match=r"libcomedi-robot3-test-none\.so.*libcomedi0"):
        Comedilib.load("libcomedi-robot3-test-none.so")


def test_from_config_reads_the_section_and_loads_the_library(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = load_config()
    if not hasattr(cfg.hal, "comedi"):  # before the lead's integration
        with pytest.raises(HalUnavailableError, match=r"no \[hal\.comedi\] section"):
            ComediIO.from_config(cfg)
    fake = FakeComedi()
    monkeypatch.setattr(Comedilib, "load", classmethod(lambda cls, name="": fake))
    section = ComediConfig(device="/dev/comedi3", active_low=True)
    shim: Any = SimpleNamespace(robot=cfg.robot, llc=cfg.llc, hal=SimpleNamespace(comedi=section),
                                **{k: getattr(cfg, k) for k in ("realtime", "sim", "rig", "calibration")})
    hal = ComediIO.from_config(shim)
    assert hal.cfg is section and hal.channels == cfg.robot.adc.channels and hal.valves == cfg.robot.valves
    assert hal.slot_groups and all(len(g) >= 1 for g in hal.slot_groups)
    hal.open(VirtualClock(8000))
    assert fake.calls[0] == ("comedi_open", b"/dev/comedi3") and set(hal.slot_groups) <= set(hal._plans)
    hal.close()
