"""Opt-in hardware tests: the drivers against the kernel's real interfaces (docs/HARDWARE.md).

Deselected by default (`-m 'not hardware'` in pyproject.toml); run them with
`pytest -m hardware` on a machine where the environment variable naming the device is set.
Each test is skipped, saying which variable, when its device is not named. The simulated
kernel devices the guide sets up make them runnable without boards:

- ROBOT3_GPIOCHIP=/dev/gpiochipN: a gpio-sim chip with >= 48 lines (its sysfs value files are
  found from the chip), for the `gpiod` backend;
- ROBOT3_COMEDI=/dev/comediN: the comedi_test driver (analog inputs; it has no DIO subdevice,
  so only the inputs are checked) or a real card, for `comedi`;
- ROBOT3_CAN=vcan0 (or a real CAN interface with a CiA 401 module: ROBOT3_CAN_MODULE=node-id),
  for `canopen` (SocketCAN through python-can);
- ROBOT3_SPIDEV=/dev/spidevB.C with an MCP3208 whose CH0 is tied to a known voltage
  (ROBOT3_SPIDEV_CH0_COUNTS=expected counts, +-ROBOT3_SPIDEV_TOLERANCE, default 40), for `spidev`.
"""

from __future__ import annotations

import glob
import os
from pathlib import Path

import pytest

from config import load_config
from config.schema import SpidevConfig
from hal.registry import create_hal
from hal.spidev_backend import SpidevInputs
from llc.clock import VirtualClock

pytestmark = pytest.mark.hardware


def _device(var: str) -> str:
    value = os.environ.get(var, "")
    if not value:
        pytest.skip(f"set {var} to run this test on real hardware (docs/HARDWARE.md)")
    return value


def _gpio_sim_values(chip: str) -> list[Path]:
    """The sysfs value files of a gpio-sim chip's lines, in offset order."""
    name = Path(chip).name
    hits = glob.glob(f"/sys/devices/platform/gpio-sim.*/{name}")
    if not hits:
        pytest.skip(f"{chip} is not a gpio-sim chip: the lines' values cannot be read back")
    lines = sorted(Path(hits[0]).glob("sim_gpio*"), key=lambda p: int(p.name.removeprefix("sim_gpio")))
    return [p / "value" for p in lines]


def test_gpiod_drives_every_line_and_leaves_them_low() -> None:
    chip = _device("ROBOT3_GPIOCHIP")
    values = _gpio_sim_values(chip)
    assert len(values) >= 48, f"{chip} has {len(values)} lines, the valves need 48"
    for path in ("ioctl", "binding"):
        cfg = load_config(None, ["llc.hal=gpiod", f"hal.gpiod.chip={chip}", f"hal.gpiod.write_path={path}"])
        hal = create_hal("gpiod", cfg)
        hal.open(VirtualClock(8000))
        try:
            assert all(v.read_text().strip() == "0" for v in values[:48])  # safe at open
            for tick, mask in enumerate((1, 1 << 47, 0x5A5A5A5A5A5A, (1 << 48) - 1)):
                hal.write_outputs(tick, mask)
                seen = [int(v.read_text()) for v in values[:48]]
                assert seen == [mask >> i & 1 for i in range(48)], path
        finally:
            hal.close()
        assert all(v.read_text().strip() == "0" for v in values[:48])  # safe at close


def test_comedi_reads_every_analog_channel_in_range() -> None:
    device = _device("ROBOT3_COMEDI")
    cfg = load_config(None, ["llc.hal=comedi", f"hal.comedi.device={device}"])
    hal = create_hal("comedi", cfg)
    hal.open(VirtualClock(8000))
    try:
        out = [-1] * hal.capabilities.analog_channels
        for ch in range(len(out)):
            hal.read_channels(ch, [ch], out)
        assert all(0 <= c < 1 << cfg.robot.adc.bits for c in out)
    finally:
        hal.close()


def test_canopen_refuses_8khz_and_talks_to_the_bus() -> None:
    channel = _device("ROBOT3_CAN")
    node = os.environ.get("ROBOT3_CAN_MODULE", "")
    cfg = load_config(None, ["llc.hal=canopen", f"hal.canopen.channel={channel}",
                             *([f"hal.canopen.node_id={node}"] if node else ["hal.canopen.sdo_setup=false"])])
    hal = create_hal("canopen", cfg)
    with pytest.raises(Exception, match="reduced-rate"):
        hal.check(8000, 1, False)
    hal.open(VirtualClock(8000))  # on a bare vcan: no module answers, sdo_setup is off
    try:
        hal.write_outputs(0, 0b1011)
    finally:
        hal.close()


def test_spidev_reads_the_known_voltage_on_channel_0() -> None:
    device = _device("ROBOT3_SPIDEV")
    expected = int(_device("ROBOT3_SPIDEV_CH0_COUNTS"))
    tolerance = int(os.environ.get("ROBOT3_SPIDEV_TOLERANCE", "40"))
    bus, cs = (int(n) for n in Path(device).name.removeprefix("spidev").split("."))
    # one chip: built directly (the robot's config wants six for its 42 channels)
    hal = SpidevInputs(SpidevConfig(devices=((bus, cs),)), 8, 12, 8000, slot_groups=((0,),))
    hal.open(VirtualClock(8000))
    try:
        out = [0] * 8
        hal.read_channels(0, [0], out)
        assert abs(out[0] - expected) <= tolerance, out[0]
    finally:
        hal.close()
