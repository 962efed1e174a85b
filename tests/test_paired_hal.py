"""`pair`: the spidev ADCs' inputs with the gpiod lines' outputs as one HAL, over both fakes
(tests/test_spidev_backend.py's SPI kernel, tests/test_gpiod_backend.py's binding and ioctl);
and the real scheduler ticking on it."""

from __future__ import annotations

from typing import Any

import pytest

from config import load_config
from config.errors import ConfigError
from config.schema import GpiodConfig, Robot3Config, SpidevConfig
from hal.base import Hal
from hal.errors import HalCapabilityError, HalError
from hal.gpiod_backend import GpiodOutputs
from hal.paired import PairedHal
from hal.registry import create_hal
from hal.spidev_backend import SpidevInputs
from llc.clock import VirtualClock
from llc.laws import ConstantDuty
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from tests.test_gpiod_backend import FakeIoctl, fake_binding
from tests.test_spidev_backend import FakeSpiKernel

CFG = load_config(None, ["llc.hal=pair"])


def make(values: dict[str, list[int]] | None = None, kernel: FakeSpiKernel | None = None,
         io: FakeIoctl | None = None) -> tuple[PairedHal, FakeSpiKernel, FakeIoctl, Any]:
    k = kernel or FakeSpiKernel("mcp3208", values)
    io = io or FakeIoctl()
    binding = fake_binding()
    adc = SpidevInputs(SpidevConfig(), 42, 12, 8000, open_fn=k.open, ioctl_fn=k.ioctl, close_fn=k.close)
    dio = GpiodOutputs(GpiodConfig(), 48, binding=binding, ioctl=io)
    return PairedHal(adc, dio), k, io, binding


def test_capabilities_take_each_side_from_its_backend() -> None:
    hal, _, _, _ = make()
    caps = hal.capabilities
    assert caps.analog_channels == 48 and caps.adc_bits == 12  # six MCP3208s
    assert caps.digital_outputs == 48 and not caps.has_hardware_safe_state  # the GPIO lines
    assert caps.max_channels_per_slot == 1 and caps.max_tick_hz == 15_625  # the ADCs' timing
    assert hal.name == "pair(spidev+gpiod)"


def test_reads_go_to_the_adc_and_writes_to_the_lines() -> None:
    values = {"/dev/spidev0.1": [0, 0, 0, 1234, 0, 0, 0, 0]}
    hal, k, io, _ = make(values)
    hal.open(VirtualClock(8000))
    assert [c[2] for c in io.calls] == [0, 0]  # the valves safe: the outputs' own open, then the pair's
    out = [0] * 42
    hal.read_channels(3, [11], out)  # channel 11 = input 3 of the second chip
    assert out[11] == 1234 and k.messages() == 1
    hal.write_outputs(3, 0b1010)
    assert io.calls[-1][2] == 0b1010
    hal.close()
    assert io.calls[-1][2] == 0 and sorted(k.closed) == sorted(k.paths)


def test_outputs_open_first_and_a_failing_adc_leaves_them_closed_and_safe() -> None:
    kernel = FakeSpiKernel("mcp3208", missing=("/dev/spidev0.3",))
    hal, _, io, binding = make(kernel=kernel)
    with pytest.raises(HalError, match=r"/dev/spidev0\.3"):
        hal.open(VirtualClock(8000))
    assert [c[2] for c in io.calls] == [0, 0]  # safe at the outputs' open, and at their close
    assert binding.requests[0].released == 1 and not hal.is_open


def test_a_failing_write_reaches_the_safe_state() -> None:
    hal, _, io, _ = make(io=FakeIoctl(fail_after=2))
    hal.open(VirtualClock(8000))
    with pytest.raises(HalError):
        hal.write_outputs(1, 0b1)
        hal.write_outputs(2, 0b11)
    assert io.calls[-1][2] == 0


def test_the_schedule_is_checked_against_both_parts() -> None:
    hal, _, _, _ = make()
    hal.check(8000, 1, False)
    with pytest.raises(HalCapabilityError, match="spidev"):
        hal.check(8000, 2, False)  # two channels a slot: too slow for the MCP3208s at 8 kHz
    with pytest.raises(HalCapabilityError):
        hal.check(200_000, 1, False)


def test_the_real_scheduler_ticks_on_it() -> None:
    hal, _, io, _ = make({f"/dev/spidev0.{c}": [100 * c + i for i in range(8)] for c in range(6)})
    scheduler = TickScheduler.from_config(CFG, ConstantDuty([(50.0, 50.0)] * 24))
    loop = TickLoop(scheduler, hal, VirtualClock(8000))
    hal.open(loop.clock)
    try:
        loop.clock.start()
        loop.run(200)
    finally:
        hal.close()
    assert scheduler.raw[11] == 100 * 1 + 3 and scheduler.raw[41] == 100 * 5 + 1
    assert any(c[2] for c in io.calls) and io.calls[-1][2] == 0  # valves driven, then safe


def test_config_picks_the_parts_by_name_and_refuses_a_pair_in_a_pair(monkeypatch: pytest.MonkeyPatch) -> None:
    made: list[str] = []

    def fake(name: str) -> Any:
        def from_config(cls: type[Hal], cfg: Robot3Config) -> Hal:
            made.append(name)
            return make()[0].inputs if name == "spidev" else make()[0].outputs
        return classmethod(from_config)

    monkeypatch.setattr(SpidevInputs, "from_config", fake("spidev"))
    monkeypatch.setattr(GpiodOutputs, "from_config", fake("gpiod"))
    hal = create_hal("pair", CFG)
    assert isinstance(hal, PairedHal) and made == ["spidev", "gpiod"]
    with pytest.raises(ConfigError, match="pair"):
        load_config(None, ["hal.pair.inputs=pair"])
