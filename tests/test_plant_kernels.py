"""The plant's compiled helpers and shortcuts against the Python they replace, to the bit: the
feet's contacts (`mechanics._touching`, `Mechanics.contacts_into`), the truth row on the contact
forces the sensors brought up to date."""

from __future__ import annotations

import numpy as np

from config import load_config
from llc.clock import VirtualClock
from sim_backend.mechanics import Mechanics, _touching
from sim_backend.sim_hal import SimHal
from tests.test_truth_kernels import reference_row


def contacts_reference(dist: list[float], geom1: list[int], geom2: list[int],
                       foot_of_geom: list[int], legs: int) -> list[bool]:
    """`Mechanics.contacts` before it was compiled: a loop over the contact list as lists."""
    touch = [False] * legs
    for d, g1, g2 in zip(dist, geom1, geom2, strict=True):
        if d <= 1e-4:
            for leg in (foot_of_geom[g1], foot_of_geom[g2]):
                if leg >= 0:
                    touch[leg] = True
    return touch


def test_touching_is_the_loop_on_contact_lists_of_every_layout() -> None:
    """Strided fields of a struct array (as MuJoCo's), one contact (contiguous), none, and
    distances on both sides of the threshold and on it."""
    rng = np.random.default_rng(11)
    foot = np.full(30, -1, dtype=np.intp)
    foot[[4, 9, 14, 19, 24, 29]] = np.arange(6)
    struct = np.dtype([("dist", np.float64), ("pad", np.float64, 3), ("geom1", np.int32),
                       ("geom2", np.int32)])
    for n in [0, 1, 2, 7, 40] * 40:
        con = np.zeros(n, dtype=struct)
        con["dist"] = rng.choice([-1e-3, 0.0, 1e-4, np.nextafter(1e-4, 1.0), 5e-3], n)
        con["geom1"] = rng.integers(0, 30, n)
        con["geom2"] = rng.integers(0, 30, n)
        out = np.full(6, 7.0)  # every entry written
        _touching(con["dist"], con["geom1"], con["geom2"], foot, out)
        want = contacts_reference(con["dist"].tolist(), con["geom1"].tolist(),
                                  con["geom2"].tolist(), foot.tolist(), 6)
        assert out.tolist() == [1.0 if t else 0.0 for t in want]


def test_contacts_into_is_the_loop_through_a_walk_of_the_plant() -> None:
    """The plant lying down, standing up and stepping (feet landing and lifting), and hung in
    the air (no contact): every step's contacts as the loop over MuJoCo's list finds them."""
    for overrides in (["sim.rest_s=0.5"], ["sim.suspended=true"]):
        cfg = load_config(None, ["llc.hal=sim", *overrides])
        hal = SimHal(cfg)
        hal.open(VirtualClock(cfg.llc.tick_hz))
        m: Mechanics = hal.mechanics
        foot = m._foot_of_geom.tolist()
        seen = set()
        for k in range(8 * 1500):
            hal.write_outputs(k, (0x5A5A5A5A5A5A >> (k // 800 % 8)) if k % 4000 < 2400 else 0xFFFFFFFF)
            if k % 8 == 7:
                con = m.data.contact
                want = contacts_reference(con.dist.tolist(), con.geom1.tolist(), con.geom2.tolist(),
                                          foot, 6)
                got = m.contacts_into(np.full(6, 7.0))
                assert got.tolist() == [1.0 if t else 0.0 for t in want]
                assert m.contacts().tolist() == want
                seen.add(sum(want))
        hal.close()
        assert seen == {0} if "sim.suspended=true" in overrides else len(seen) > 2


def test_truth_rows_after_a_read_are_the_rows_written_piece_by_piece() -> None:
    """A read every tick, so that most rows come after `_sense` took MuJoCo's contact forces at
    that state and the row reuses them: every row equals the old code's row of the same state,
    whose foot forces MuJoCo computes anew."""
    cfg = load_config(None, ["llc.hal=sim", "sim.rest_s=0.5", "sim.truth_hz=1000"])
    hal = SimHal(cfg)
    hal.open(VirtualClock(cfg.llc.tick_hz))
    rec, raw = hal.truth_recorder, [0] * hal.capabilities.analog_channels
    rows = reused = 0
    for k in range(12000):
        sensed = hal._sensed
        hal.write_outputs(k, (0x5A5A5A5A5A5A >> (k // 800 % 8)) if k % 2400 < 1600 else 0xFFFFFFFF)
        if rec.pushed > rows:  # the row just taken: the same state is still there
            reused += sensed
            (got,) = rec.drain()
            assert np.array_equal(got, reference_row(hal)), k
            rows = rec.pushed
        hal.read_channels(k, (k % 42, (k + 21) % 42), raw)
    hal.close()
    assert rows > 1000 and reused > 0.9 * rows
