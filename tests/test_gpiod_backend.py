"""The `gpiod` HAL backend against a fake of libgpiod v2's bindings and of the kernel's line-set
ioctl: the exact request (chip, offsets, direction, initial value), the exact bits of every
write on both paths, the safe state on open, close and every error."""

from __future__ import annotations

import dataclasses
import inspect
import struct
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from config import load_config
from config.errors import ConfigError
from config.schema import GpiodConfig
from hal.errors import HalCapabilityError, HalError
from hal.gpiod_backend import GPIO_V2_LINE_SET_VALUES_IOCTL, GpiodOutputs
from hal.registry import create_hal
from llc.clock import VirtualClock

VALVES = 48
ALL = (1 << VALVES) - 1


class FakeRequest:
    def __init__(self, offsets: list[int], fd: int = 17) -> None:
        self.offsets = offsets
        self.fd = fd
        self.set_calls: list[dict[int, Any]] = []
        self.released = 0

    def set_values(self, values: dict[int, Any]) -> None:
        self.set_calls.append(dict(values))

    def release(self) -> None:
        self.released += 1


def fake_binding(grant: list[int] | None = None) -> SimpleNamespace:
    """A stand-in for the `gpiod` module: records `request_lines` and grants the lines in
    `grant` order (default: the order asked)."""
    value = SimpleNamespace(INACTIVE="INACTIVE", ACTIVE="ACTIVE")
    direction = SimpleNamespace(OUTPUT="OUTPUT")
    calls: list[dict[str, Any]] = []
    requests: list[FakeRequest] = []

    def request_lines(path: str, config: dict[tuple[int, ...], Any],
                      consumer: str | None = None) -> FakeRequest:
        (lines, settings), = config.items()
        calls.append({"path": path, "lines": list(lines), "settings": settings, "consumer": consumer})
        requests.append(FakeRequest(list(grant) if grant is not None else list(lines)))
        return requests[-1]

    def line_settings(**kwargs: Any) -> dict[str, Any]:
        return kwargs

    return SimpleNamespace(line=SimpleNamespace(Value=value, Direction=direction),
                           request_lines=request_lines, LineSettings=line_settings, calls=calls,
                           requests=requests)


class FakeIoctl:
    def __init__(self, fail_after: int | None = None) -> None:
        self.calls: list[tuple[int, int, int, int]] = []  # fd, request, bits, mask
        self.fail_after = fail_after

    def __call__(self, fd: int, request: int, buf: bytearray, mutate: bool) -> int:
        assert len(buf) == 16 and mutate
        bits, mask = struct.unpack("<QQ", bytes(buf))
        self.calls.append((fd, request, bits, mask))
        if self.fail_after is not None and len(self.calls) > self.fail_after:
            raise OSError(5, "Input/output error")
        return 0


def make(cfg: GpiodConfig | None = None, grant: list[int] | None = None,
         ioctl: FakeIoctl | None = None) -> tuple[GpiodOutputs, SimpleNamespace, FakeIoctl]:
    binding, io = fake_binding(grant), ioctl or FakeIoctl()
    hal = GpiodOutputs(cfg or GpiodConfig(), VALVES, binding=binding, ioctl=io)
    hal.open(VirtualClock(8000))
    return hal, binding, io


def test_open_requests_every_valve_line_as_an_inactive_output_and_writes_the_safe_state() -> None:
    cfg = GpiodConfig(chip="/dev/gpiochip3", lines=tuple(range(100, 148)), active_low=True,
                      consumer="robot3-test")
    hal, binding, io = make(cfg)
    (call,) = binding.calls  # one request for all the lines
    assert call["path"] == "/dev/gpiochip3" and call["consumer"] == "robot3-test"
    assert call["lines"] == list(range(100, 148))
    assert call["settings"] == {"direction": "OUTPUT", "output_value": "INACTIVE", "active_low": True}
    assert io.calls == [(17, GPIO_V2_LINE_SET_VALUES_IOCTL, 0, ALL)]  # every line inactive
    assert GPIO_V2_LINE_SET_VALUES_IOCTL == 0xC010B40F  # _IOWR(0xB4, 0x0F, 16 bytes), linux/gpio.h
    caps = hal.capabilities
    assert caps.digital_outputs == VALVES and caps.analog_channels == 0 and not caps.has_hardware_safe_state


def test_a_write_is_one_ioctl_with_the_mask_as_bits_and_every_line_in_the_mask() -> None:
    hal, _, io = make()
    hal.write_outputs(5, 0b1011 | 1 << 47)
    assert io.calls[-1] == (17, GPIO_V2_LINE_SET_VALUES_IOCTL, 0b1011 | 1 << 47, ALL)
    hal.write_outputs(6, 1 << 48 | 1)  # bits beyond the valves are masked off by the base class
    assert io.calls[-1][2] == 1 and len(io.calls) == 3


@given(st.integers(0, ALL), st.permutations(list(range(VALVES))))
def test_a_granted_order_other_than_asked_is_followed_bit_for_bit(mask: int, order: list[int]) -> None:
    offsets = [200 + i for i in range(VALVES)]
    granted = [offsets[i] for i in order]  # the request lists the lines in this order
    hal, _, io = make(GpiodConfig(lines=tuple(offsets)), grant=granted)
    hal.write_outputs(1, mask)
    bits = io.calls[-1][2]
    for v in range(VALVES):
        assert (bits >> granted.index(offsets[v]) & 1) == (mask >> v & 1)


def test_unchanged_masks_make_no_system_call_but_the_safe_state_always_goes_out() -> None:
    hal, _, io = make()
    hal.write_outputs(1, 0b110)
    hal.write_outputs(2, 0b110)
    hal.write_outputs(3, 0b110)
    assert len(io.calls) == 2  # the open's safe state and the first write
    hal.safe_state()
    hal.safe_state()
    assert [c[2] for c in io.calls[2:]] == [0, 0]
    every, _, io2 = make(GpiodConfig(skip_unchanged=False))
    for tick in range(3):
        every.write_outputs(tick, 0b110)
    assert len(io2.calls) == 4


def test_the_binding_path_sets_every_line_by_offset() -> None:
    cfg = GpiodConfig(lines=tuple(range(10, 58)), write_path="binding")
    hal, binding, io = make(cfg)
    request = binding.requests[0]
    hal.write_outputs(1, 0b101)
    assert io.calls == []  # no direct ioctl on this path
    assert request.set_calls[0] == {o: "INACTIVE" for o in range(10, 58)}  # the open's safe state
    expected = {o: "INACTIVE" for o in range(10, 58)}
    expected[10] = expected[12] = "ACTIVE"
    assert request.set_calls[-1] == expected


def test_a_failed_write_reaches_the_safe_state_and_raises_one_hal_error() -> None:
    hal, _, io = make(ioctl=FakeIoctl(fail_after=1))  # the open's write succeeds, then EIO
    with pytest.raises(HalError, match="gpiod: write at tick 9 failed"):
        hal.write_outputs(9, 0b1)
    assert io.calls[-1][2] == 0 and hal.last_mask == 0  # the safe-state attempt came after


def test_close_writes_the_safe_state_then_releases_the_lines() -> None:
    hal, binding, io = make()
    hal.write_outputs(1, 0b11)
    hal.close()
    assert io.calls[-1][2] == 0 and binding.requests[0].released == 1
    hal.close()  # twice is fine
    assert binding.requests[0].released == 1


def test_lines_granted_other_than_asked_and_bad_settings_are_refused() -> None:
    with pytest.raises(HalError, match="granted lines"):
        make(grant=list(range(1, 49)))
    with pytest.raises(HalError, match="47 offsets for 48 valves"):
        GpiodOutputs(GpiodConfig(lines=tuple(range(47))), VALVES, binding=fake_binding())
    for override, fragment in (("hal.gpiod.write_path=fast", "write_path"),
                               ("hal.gpiod.chip=gpiochip0", "chip"),
                               ("hal.gpiod.lines=[1, 1]", "repeat"), ("hal.gpiod.nope=1", "nope")):
        with pytest.raises(ConfigError, match=fragment):
            load_config(None, [override])


def test_it_has_no_analog_inputs() -> None:
    hal, _, _ = make()
    hal.read_channels(1, [], [])  # a slot that samples nothing is fine
    with pytest.raises(HalCapabilityError, match="outputs only"):
        hal.read_channels(1, [3], [0] * 42)


def test_the_fake_speaks_the_real_bindings_api() -> None:
    """The names and keywords the backend uses exist in libgpiod v2's package as installed."""
    gpiod = pytest.importorskip("gpiod")
    assert hasattr(gpiod.line.Value, "ACTIVE") and hasattr(gpiod.line.Value, "INACTIVE")
    assert hasattr(gpiod.line.Direction, "OUTPUT")
    assert {"path", "config", "consumer"} <= set(inspect.signature(gpiod.request_lines).parameters)
    settings = set(inspect.signature(gpiod.LineSettings).parameters)
    assert {"direction", "output_value", "active_low"} <= settings
    for member in ("set_values", "release", "fd", "offsets"):
        assert hasattr(gpiod.LineRequest, member)


def test_the_registry_builds_it_and_opening_a_missing_chip_is_one_clear_error() -> None:
    pytest.importorskip("gpiod")
    cfg = load_config(None, ["llc.hal=gpiod", "hal.gpiod.chip=/dev/gpiochip-robot3-test-none"])
    hal = create_hal("gpiod", cfg)
    assert isinstance(hal, GpiodOutputs)
    with pytest.raises(HalError, match="gpiod: open failed"):
        hal.open(VirtualClock(8000))
    assert not hal.is_open


def test_config_defaults() -> None:
    cfg = load_config().hal.gpiod
    assert dataclasses.asdict(cfg) == dataclasses.asdict(GpiodConfig())


def test_the_write_path_benchmark_runs_and_names_the_faster_path() -> None:
    from tools.bench_gpiod import bench_gpiod

    out = bench_gpiod(load_config(), writes=200, repeats=1)
    faster = "ioctl" if out["ioctl_ns"] < out["binding_ns"] else "binding"
    assert out["faster_path"] == faster  # the name follows the two figures it compares
