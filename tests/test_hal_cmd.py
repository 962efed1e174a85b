"""`robot3 hal probe|toggle`: probe on every backend that opens here, and against the gpiod
backend over the fake binding of tests/test_gpiod_backend.py (the exact writes a toggle makes)."""

from __future__ import annotations

import json
from typing import Any

import pytest

from config import load_config
from config.schema import Robot3Config
from hal import BACKENDS, HalError, HalUnavailableError, create_hal
from hal.gpiod_backend import GpiodOutputs
from llc.rtclock import RealTimeClock
from tests.test_gpiod_backend import FakeIoctl, fake_binding
from tools.cli import main
from tools.hal_cmd import probe


def _json(capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_probe_lists_the_backend_and_reads_every_channel(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hal", "probe", "--hal", "null", "--json"]) == 0
    r = _json(capsys)
    assert r["backend"] == "null" and r["analog_channels"] == 42 and r["digital_outputs"] == 48
    assert r["counts"] == [2048] * 42


# the backends that need no device, so open on every machine: probe must work on them here
OPENS_EVERYWHERE = ("null", "sim", "rig")


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_probe_works_on_every_backend_that_opens_here(name: str) -> None:
    """Probe reads every channel once of any registered backend; one whose device or library
    this machine lacks cannot open, and is skipped naming why (but not those of OPENS_EVERYWHERE)."""
    cfg = load_config(None, [f"llc.hal={name}"])
    try:
        hal = create_hal(name, cfg)
        hal.open(RealTimeClock(cfg.llc.tick_hz))
    except (HalError, HalUnavailableError) as exc:
        assert name not in OPENS_EVERYWHERE, exc
        pytest.skip(f"{name} cannot open on this machine: {exc}")
    try:
        r = probe(hal)
    except HalError as exc:  # the replay backend has no samples but a recording's
        assert name == "replay" and "the recording does not hold" in str(exc), exc
        pytest.skip(f"{name} reads only a recorded run's samples: {exc}")
    finally:
        hal.close()
    assert r["backend"] == name and len(r["counts"]) == hal.capabilities.analog_channels
    assert all(0 <= c < 1 << hal.capabilities.adc_bits for c in r["counts"])
    assert hal.last_mask == 0  # probe never energizes anything


def test_probe_of_the_simulated_robot_reads_its_resting_pots(capsys: pytest.CaptureFixture[str]) -> None:
    """The sim backend's pots say where the resting robot's joints are: not all at mid-scale."""
    assert main(["hal", "probe", "--hal", "sim", "--json"]) == 0
    r = _json(capsys)
    cfg = load_config(None, [])
    pots = [r["counts"][j.pot_channel] for j in cfg.robot.joints]
    assert len(set(pots)) > 3 and all(0 < c < 4095 for c in pots)


@pytest.fixture
def fake_gpiod(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    made: dict[str, Any] = {}

    def from_config(cls: type[GpiodOutputs], cfg: Robot3Config) -> GpiodOutputs:
        made["binding"], made["ioctl"] = fake_binding(), FakeIoctl()
        return cls(cfg.hal.gpiod, cfg.robot.valves, binding=made["binding"], ioctl=made["ioctl"])

    monkeypatch.setattr(GpiodOutputs, "from_config", classmethod(from_config))
    return made


def test_probe_of_gpiod_shows_the_chip_and_the_granted_lines(fake_gpiod: dict[str, Any],
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hal", "probe", "--hal", "gpiod", "--json", "--set", "hal.gpiod.chip=/dev/gpiochip2"]) == 0
    r = _json(capsys)
    assert r["chip"] == "/dev/gpiochip2" and r["granted_order"] == list(range(48)) and r["counts"] == []
    assert [c[2] for c in fake_gpiod["ioctl"].calls] == [0, 0]  # safe at open and at close


def test_toggle_energizes_one_valve_at_a_time_and_ends_safe(fake_gpiod: dict[str, Any],
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hal", "toggle", "--hal", "gpiod", "--valves", "3,40", "--on-s", "0.01", "--yes",
                 "--json"]) == 0
    r = _json(capsys)
    assert r["valves"] == [3, 40]
    bits = [c[2] for c in fake_gpiod["ioctl"].calls]
    assert bits == [0, 1 << 3, 0, 1 << 40, 0, 0]  # open safe, on, off, on, off, close safe


def test_toggle_asks_first_and_refuses_without_a_terminal(monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr("sys.stdin.isatty", lambda: False)
    assert main(["hal", "toggle", "--hal", "null"]) == 2
    assert "--yes" in capsys.readouterr().err
    monkeypatch.setattr("sys.stdin.isatty", lambda: True)
    monkeypatch.setattr("builtins.input", lambda prompt: "n")
    assert main(["hal", "toggle", "--hal", "null"]) == 1
    assert "nothing was energized" in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "fragment"), [
    (["hal", "toggle", "--hal", "null", "--yes", "--valves", "48"], "valves are 0..47"),
    (["hal", "toggle", "--hal", "null", "--yes", "--valves", "a"], "separated by commas"),
    (["hal", "probe", "--hal", "nope"], "unknown HAL backend"),
    (["hal", "toggle", "--hal", "null", "--yes", "--on-s", "0"], "--on-s"),
])
def test_bad_arguments_are_one_line_and_exit_2(argv: list[str], fragment: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert fragment in capsys.readouterr().err


def test_latency_test_runs_an_outputs_only_backend_with_null_inputs(
        fake_gpiod: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    """`robot3 latency-test --hal gpiod`: the gpiod lines are written every changed tick (the
    fake ioctl counts them) and the inputs come from the null backend."""
    assert main(["latency-test", "--scheduler-only", "--hal", "gpiod", "--seconds", "0.05", "--json",
                 "--set", "realtime.fifo_priority=0", "--set", "realtime.cpu=-1"]) == 0
    r = _json(capsys)
    assert r["hal"] == "gpiod" and r["null_side"] == "inputs" and r["ticks"] == 400
    bits = [c[2] for c in fake_gpiod["ioctl"].calls]
    assert len(bits) > 10 and any(bits) and bits[-1] == 0  # 50 % duties switched, then safe
