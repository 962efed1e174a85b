"""The plant's tick path into preallocated buffers, against the allocating code it replaced, to
the bit: `Pneumatics.advance(out=...)`, `SimHal`'s turn of three air outputs, the joint state
as views of MuJoCo's own arrays."""

from __future__ import annotations

import numpy as np

from config import load_config
from llc.clock import VirtualClock
from sim_backend.pneumatics import Pneumatics
from sim_backend.sim_hal import SimHal

CFG = load_config(None, ["llc.hal=sim", "sim.truth_hz=1000", "sim.valve_variability=0.3"])


def mask_at(k: int) -> int:
    return (0x5A5A5A5A5A5A >> (k // 160 % 8)) if k % 2400 < 1600 else 0xFFFFFFFF


def test_advance_into_out_is_advance() -> None:
    a, b = Pneumatics.from_config(CFG), Pneumatics.from_config(CFG)
    out = np.zeros((2, a.n_joints))
    q = a.transmissions.mid_rad.copy()
    rng = np.random.default_rng(5)
    for step in range(600):
        for k in range(8):
            a.set_valves(8 * step + k, mask_at(8 * step + k))
            b.set_valves(8 * step + k, mask_at(8 * step + k))
        qd = rng.normal(0.0, 0.5, a.n_joints)
        want = a.advance(8 * step + 8, q, qd)
        got = b.advance(8 * step + 8, q, qd, out)
        assert got.base is out or got is out[1]
        assert np.array_equal(got, want) and np.array_equal(out[0], a.force)
        q = q + 1e-3 * qd


def truth_rows(hal: SimHal, ticks: int) -> np.ndarray:
    hal.open(VirtualClock(CFG.llc.tick_hz))
    out, rows = [0] * hal.capabilities.analog_channels, []
    for k in range(ticks):
        hal.write_outputs(k, mask_at(k))
        hal.read_channels(k, (k % 42,), out)
        rows.append(hal.truth_recorder.drain())
    hal.close()
    return np.concatenate(rows)


def test_sim_hal_with_buffers_records_what_it_did_allocating() -> None:
    """One run with the turn of air outputs and the joint state as MuJoCo's own arrays, one
    with a new array every advance and every step (the code before): the same truth rows,
    every one."""
    fast = SimHal(CFG)
    slow = SimHal(CFG)
    assert fast.mechanics.joint_state_views() is not None  # else the fast run copies too
    advance, joint_state = slow.pneumatics.advance, slow.mechanics.joint_state

    def advance_new(to_tick: int, q: np.ndarray, qd: np.ndarray, out: object = None) -> np.ndarray:
        return advance(to_tick, q, qd)

    def state_new(q: np.ndarray, qd: np.ndarray) -> None:  # rebinds the HAL's arrays each step
        slow.q, slow.qd = joint_state()

    slow.pneumatics.advance = advance_new  # type: ignore[method-assign]
    slow.mechanics.joint_state_views = lambda: None  # type: ignore[method-assign]
    slow.mechanics.joint_state_into = state_new  # type: ignore[method-assign]
    got, want = truth_rows(fast, 6000), truth_rows(slow, 6000)
    assert len(got) > 500 and np.array_equal(got, want)
    assert fast.q.base is not None and slow.q.base is None  # views of MuJoCo's; new copies


def test_the_joint_state_views_are_what_a_copy_after_each_step_reads() -> None:
    """`Mechanics.joint_state_views` at every step, a reset and a settle (`rest_s`): what
    `joint_state` copies then."""
    cfg = load_config(None, ["llc.hal=sim", "sim.rest_s=0.2"])
    hal = SimHal(cfg)
    m = hal.mechanics
    views = m.joint_state_views()
    assert views is not None
    q, qd = views
    rng = np.random.default_rng(2)
    for seed in (0, 3):
        m.reset(seed)
        for _ in range(300):
            want_q, want_qd = m.joint_state()
            assert np.array_equal(q, want_q) and np.array_equal(qd, want_qd)
            m.step(rng.normal(0.0, 2.0, len(q)))
