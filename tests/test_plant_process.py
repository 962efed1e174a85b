"""The `plant` HAL backend and the plant process's core: the `sim` plant behind shared memory.

One contract class runs against both the in-process `sim` backend and the `plant` backend (with
the plant server stepped after every write, as a plant that is never late would), then the
plant process's own promises: the same valve timeline gives the same physics as the `sim` HAL
in lockstep, bit for bit; samples are stamped and never ahead of the LLC; a shape mismatch, a
missing plant, a lost history and a stopped plant are refused with one clear error.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from config import load_config
from hal import create_hal
from hal.base import Hal
from hal.errors import HalError
from hal.plant_process import PlantProcessHal
from hal.plant_shm import PLANT_FAILED, W_PLANT_STATE, W_PLANT_TICK, PlantMemory, PlantShape
from llc.clock import VirtualClock
from sim_backend.plant_server import PlantServer, PlantServerError
from sim_backend.sim_hal import SimHal
from tests.marks import WALL_CLOCK_DAEMONS

SUSPENDED = ["sim.suspended=true"]


class SteppedPlant:
    """The `plant` backend with its server stepped after every write (a plant never late)."""

    def __init__(self, hal: PlantProcessHal, server: PlantServer) -> None:
        self.hal, self.server = hal, server

    def write_outputs(self, tick: int, mask: int) -> None:
        self.hal.write_outputs(tick, mask)
        self.server.serve()


def _plant(tmp_path: Path, overrides: list[str]) -> tuple[PlantProcessHal, PlantServer]:
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = str(tmp_path / "plant")
    cfg = load_config(None, [*overrides, f"hal.plant.path={path}", "llc.hal=plant"])
    server = PlantServer.create(cfg)
    server.open()
    hal = create_hal("plant", cfg)
    assert isinstance(hal, PlantProcessHal)
    return hal, server


@pytest.fixture(params=["sim", "plant"])
def backend(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[Hal, PlantServer | None]]:
    if request.param == "sim":
        cfg = load_config(None, SUSPENDED)
        yield SimHal(cfg), None
        return
    hal, server = _plant(tmp_path, SUSPENDED)
    yield hal, server
    server.close()


def _step(server: PlantServer | None) -> None:
    if server is not None:
        server.serve()


class TestSimulatedBackends:
    """What the LLC may rely on of a simulated plant, in process or not."""

    def test_open_and_close_leave_every_valve_safe(self, backend: tuple[Hal, PlantServer | None]) -> None:
        hal, server = backend
        cfg = load_config(None, SUSPENDED)
        hal.open(VirtualClock(cfg.llc.tick_hz))
        hal.write_outputs(0, (1 << 48) - 1)
        _step(server)
        hal.close()
        _step(server)
        assert hal.last_mask == 0
        plant = server.hal if server is not None else hal
        assert isinstance(plant, SimHal) and not any(plant.pneumatics.valve_energized())

    def test_air_moves_a_joint_and_counts_stay_on_scale(
            self, backend: tuple[Hal, PlantServer | None]) -> None:
        hal, server = backend
        cfg = load_config(None, SUSPENDED)
        joint = cfg.robot.joints[3]
        hal.open(VirtualClock(cfg.llc.tick_hz))
        out = [0] * cfg.robot.adc.channels
        seen = []
        for k in range(2400):  # 0.3 s of the extensor valve open
            hal.write_outputs(k, 1 << joint.extensor_valve)
            _step(server)
            if k % 8 == 0:
                hal.read_channels(k, (joint.pot_channel,), out)
                seen.append(out[joint.pot_channel])
        hal.close()
        assert all(0 <= c <= cfg.robot.adc.max_count for c in seen)
        assert seen[-1] - seen[0] > 20

    def test_masks_beyond_the_valves_never_reach_the_plant(
            self, backend: tuple[Hal, PlantServer | None]) -> None:
        hal, server = backend
        cfg = load_config(None, SUSPENDED)
        hal.open(VirtualClock(cfg.llc.tick_hz))
        hal.write_outputs(0, 1 << 60 | 1)
        _step(server)
        plant = server.hal if server is not None else hal
        assert isinstance(plant, SimHal) and plant.pneumatics.mask == 1
        hal.close()


def _assert_same_physics(plant: SimHal, reference: SimHal) -> None:
    """The same tick, the same body and the same air, to the bit."""
    assert plant.plant_tick == reference.plant_tick
    assert np.array_equal(plant.mechanics.data.qpos, reference.mechanics.data.qpos)
    assert np.array_equal(plant.pneumatics.p, reference.pneumatics.p)


def test_the_same_valve_timeline_gives_the_same_physics_bit_for_bit(tmp_path: Path) -> None:
    """The plant process replays the LLC's edges into the same SimHal calls lockstep makes, so
    the body and the air after a second of valve traffic are the lockstep plant's, to the bit,
    however often the server steps (here: every 3rd tick and every 50th)."""
    cfg = load_config(None, [])
    rng = np.random.default_rng(7)
    masks = [int(m) for m in rng.integers(0, 1 << 48, size=80)]

    def mask_at(k: int) -> int:
        return masks[(k // 100) % len(masks)] if k % 100 < 40 else 0

    reference = SimHal(cfg)
    reference.open(VirtualClock(cfg.llc.tick_hz))
    for k in range(8000):
        reference.write_outputs(k, mask_at(k))
    reference.read_channels(7999, (0,), [0] * 42)
    for every in (3, 50):
        hal, server = _plant(tmp_path / str(every), [])
        hal.open(VirtualClock(cfg.llc.tick_hz))
        for k in range(8000):
            hal.write_outputs(k, mask_at(k))
            if k % every == 0:
                server.serve()
        server.serve()
        _assert_same_physics(server.hal, reference)
        hal.close()
        server.close()


def test_samples_are_stamped_and_never_ahead_of_the_llc(tmp_path: Path) -> None:
    hal, server = _plant(tmp_path, SUSPENDED)
    cfg = load_config(None, SUSPENDED)
    hal.open(VirtualClock(cfg.llc.tick_hz))
    w = server.memory.words
    for k in range(100):
        hal.write_outputs(k, 0)
        if k % 10 == 0:
            server.serve()
            assert w[W_PLANT_TICK] == k
        assert w[W_PLANT_TICK] <= k
    hal.read_channels(99, (0,), [0] * 42)
    assert hal.sample_age_max_ticks == 9  # served at 90, read at 99
    hal.close()
    server.close()


def test_a_missing_plant_and_a_different_robot_are_refused(tmp_path: Path) -> None:
    cfg = load_config(None, [f"hal.plant.path={tmp_path / 'none'}"])
    with pytest.raises(HalError, match="no plant process"):
        create_hal("plant", cfg).open(VirtualClock(cfg.llc.tick_hz))
    path = str(tmp_path / "other")
    other = PlantMemory.create(path, PlantShape(4000, 48, 42, 1024))
    cfg = load_config(None, [f"hal.plant.path={path}"])
    with pytest.raises(HalError, match="tick_hz 4000, this LLC 8000"):
        create_hal("plant", cfg).open(VirtualClock(cfg.llc.tick_hz))
    other.close()
    assert not Path(path).exists()  # the plant's file goes with the plant


def test_a_lost_valve_history_fails_the_plant_and_then_the_llc(tmp_path: Path) -> None:
    hal, server = _plant(tmp_path, [*SUSPENDED, "hal.plant.capacity=1024", "hal.plant.stale_ms=10"])
    cfg = load_config(None, SUSPENDED)
    hal.open(VirtualClock(cfg.llc.tick_hz))
    for k in range(1100):  # a change every tick, the plant never stepping
        hal.write_outputs(k, k & 1)
    with pytest.raises(PlantServerError, match="valve history is lost"):
        server.serve()
    server.memory.words[W_PLANT_STATE] = PLANT_FAILED
    with pytest.raises(HalError, match="failed"):
        hal.read_channels(1100, (0,), [0] * 42)
    assert hal.last_mask == 0  # the fault reached the safe state
    server.close(failed=True)


def test_a_stopped_plant_is_a_failed_device(tmp_path: Path) -> None:
    hal, server = _plant(tmp_path, [*SUSPENDED, "hal.plant.stale_ms=10"])
    cfg = load_config(None, SUSPENDED)
    hal.open(VirtualClock(cfg.llc.tick_hz))
    out = [0] * 42
    hal.write_outputs(0, 0)
    hal.read_channels(80, (0,), out)  # 10 ms: at the bound, still served
    with pytest.raises(HalError, match="samples are 81 ticks old"):
        hal.read_channels(81, (0,), out)
    server.close()


@WALL_CLOCK_DAEMONS
def test_robot3_plant_serves_an_llc_in_another_process(tmp_path: Path) -> None:
    """The `robot3 plant` process: ready once its file is there, ends when the LLC closes."""
    path = tmp_path / "plant"
    cfg = load_config(None, [*SUSPENDED, f"hal.plant.path={path}"])
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "plant", "--set", "sim.suspended=true",
                             "--set", f"hal.plant.path={path}", "--duration", "60", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline() if proc.stderr is not None else ""
        assert "serving" in line, line
        hal = create_hal("plant", cfg)
        hal.open(VirtualClock(cfg.llc.tick_hz))
        hal.write_outputs(0, 1)
        hal.write_outputs(8000, 0)  # a second later, with nothing between
        hal.close()
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    import json

    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["ended"] == "llc closed" and summary["served_tick"] == 8000
    assert summary["edges"] >= 2 and not path.exists()


def test_a_stalled_llc_leaves_the_plant_going_on_its_held_outputs(tmp_path: Path) -> None:
    """While the LLC stalls (its latest tick more than `hal.plant.hold_ms` behind the wall
    clock) the plant goes on to that far behind the clock on the mask the outputs hold, so the
    LLC's first read after the stall is fresh; the physics is the lockstep plant's whose LLC
    wrote the held mask through the stall, and a mask stamped before the stall but written
    after it takes effect when served (a late digital write)."""
    cfg = load_config(None, [])
    hold = round(cfg.hal.plant.hold_ms * 1e-3 * cfg.llc.tick_hz)
    rng = np.random.default_rng(11)
    masks = [int(m) for m in rng.integers(0, 1 << 48, size=40)]

    def mask_at(k: int) -> int:
        return masks[(k // 100) % len(masks)] if k % 100 < 40 else 0

    stall_from, now = 1000, 2000  # the LLC wrote ticks < 1000, then nothing until the clock was at 2000
    late_mask = mask_at(stall_from - 1) ^ 0b1011  # stamped 1990, written after the plant served 1984
    served_at = now - hold
    reference = SimHal(cfg)
    reference.open(VirtualClock(cfg.llc.tick_hz))
    for k in range(3000):
        if k < stall_from:
            mask = mask_at(k)
        elif k < served_at:
            mask = mask_at(stall_from - 1)  # held
        elif k < now:
            mask = late_mask
        else:
            mask = mask_at(k)
        reference.write_outputs(k, mask)

    hal, server = _plant(tmp_path, [])
    hal.open(VirtualClock(cfg.llc.tick_hz))
    w = server.memory.words
    for k in range(stall_from):
        hal.write_outputs(k, mask_at(k))
        if k % 10 == 0:
            server.serve(k + hold)  # the clock within the hold of the LLC's tick: not stalled
            assert w[W_PLANT_TICK] == k  # never ahead of the LLC
    server.serve(stall_from - 1 + hold)
    assert w[W_PLANT_TICK] == stall_from - 1 and server.counters.holds == 0
    assert server.serve(now)  # the LLC stalls: the plant goes on without it
    assert w[W_PLANT_TICK] == served_at
    assert server.counters.held_ticks == served_at - (stall_from - 1) and server.counters.holds == 1
    hal.write_outputs(served_at - 10, late_mask)  # stamped before the plant's tick
    for k in range(now, 3000):
        hal.write_outputs(k, mask_at(k))
        if k % 7 == 0:
            server.serve(k + 1)
    server.serve()
    assert server.counters.late_edges == 1
    _assert_same_physics(server.hal, reference)
    hal.close()
    server.close()
