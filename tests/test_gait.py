"""The gait core (hlc/gait/): Cruse leg coordination, swing/stance foot trajectories."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from config import ConfigError, load_config
from config.schema import GaitConfig
from hlc.gait.analysis import (
    mean_swinging,
    neighbour_overlap,
    phase_distance,
    relative_phases,
    swing_onsets,
)
from hlc.gait.cruse import LEGS, Coupling, CruseNetwork, LegCommand, leg_index, min_jerk, network, simulate
from hlc.gait.trajectory import StepFrame, foot_position, foot_target, stance_point, swing_point

CFG = GaitConfig()
DT = 0.01
FAST = 0.4  # m/s: stance from AEP to nominal PEP takes 0.3 s, as long as a swing
SLOW = 0.05  # m/s: 2.4 s of stance per 0.3 s swing
TRIPOD_A = ("L1", "R2", "L3")
TRIPOD_B = ("R1", "L2", "R3")
ZERO = dataclasses.replace(CFG, m1_ipsi=0.0, m1_contra=0.0, m1_caudal=0.0, m2_ipsi=0.0,
                           m2_contra=0.0, m3_ipsi=0.0, m3_contra=0.0)

positions = st.lists(st.floats(CFG.posterior_limit, 1.0, allow_nan=False), min_size=6, max_size=6)
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])


def run(pos: list[float], speed: float, duration: float, cfg: GaitConfig = CFG
        ) -> tuple[np.ndarray, np.ndarray]:
    return simulate(CruseNetwork(cfg, positions=pos), duration, DT, speed)


def phases(pos: list[float], speed: float, duration: float, after: float,
           cfg: GaitConfig = CFG, reference: str = "L1") -> dict[str, float]:
    return phases_of(*run(pos, speed, duration, cfg), after, reference)


def phases_of(t: np.ndarray, s: np.ndarray, after: float, reference: str = "L1") -> dict[str, float]:
    ph = relative_phases(swing_onsets(t, s), leg_index(reference), after=after)
    return dict(zip(LEGS, ph.tolist(), strict=True))


# -- emergent gaits -------------------------------------------------------------------------------

@SETTINGS
@given(positions)
def test_tripod_emerges_at_high_speed(pos: list[float]) -> None:
    t, s = run(pos, FAST, 20.0)
    ph = phases_of(t, s, after=10.0)  # one run for both checks
    for leg in TRIPOD_A:
        assert phase_distance(ph[leg], 0.0) < 0.05, (leg, ph)
    for leg in TRIPOD_B:
        assert phase_distance(ph[leg], 0.5) < 0.05, (leg, ph)
    assert mean_swinging(s[t > 10.0]) == pytest.approx(3.0, abs=0.1)


@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(positions)
def test_slow_speed_gives_a_back_to_front_wave(pos: list[float]) -> None:
    t, s = run(pos, SLOW, 60.0)
    assert mean_swinging(s[t > 30.0]) < 1.0  # a tripod has 3
    onsets = swing_onsets(t, s)
    for side in "LR":
        ph = relative_phases(onsets, leg_index(f"{side}1"), after=30.0)
        rear, middle = ph[leg_index(f"{side}3")], ph[leg_index(f"{side}2")]
        assert 0.5 < rear < middle < 1.0, (side, ph)  # rear lifts first, then middle, then front


def test_fewer_legs_swing_the_slower_the_walk() -> None:
    pos = [0.9, 0.1, 0.4, 0.7, 0.2, 0.6]
    means = []
    for speed in (0.05, 0.1, 0.2, FAST):
        t, s = run(pos, speed, 40.0)
        means.append(mean_swinging(s[t > 20.0]))
    assert means == sorted(means) and means[0] < 1.0 and means[-1] == pytest.approx(3.0, abs=0.1)
    assert max(s.sum(axis=1)) == 3


@SETTINGS
@given(positions, st.lists(st.floats(0.0, 1.0, allow_nan=False), min_size=1, max_size=5),
       st.lists(st.booleans(), min_size=6, max_size=6))
def test_neighbours_never_swing_together(pos: list[float], speeds: list[float],
                                         contact: list[bool]) -> None:
    net = CruseNetwork(positions=pos)
    swing = []
    for k, speed in enumerate(speeds):  # a run of speed changes, with touch-down reports
        for n in range(400):
            cmds = net.step(DT, speed, contact if (n + k) % 3 == 0 else None)
            swing.append([c.swing for c in cmds])
    assert neighbour_overlap(np.array(swing)) == []


# -- the coordination comes from the mechanisms ---------------------------------------------------

def test_zero_strengths_leave_the_legs_uncoordinated() -> None:
    pos = [0.1, 0.55, 0.9, 0.3, 0.75, 0.2]
    # Uncoupled, each leg keeps its own cycle: period = stance (1 unit) + swing, in units.
    period = 1.0 + CFG.swing_duration_s * FAST / CFG.stance_length_m
    free = phases(pos, FAST, 20.0, after=10.0, cfg=ZERO)
    for i, leg in enumerate(LEGS):
        assert phase_distance(free[leg], (pos[i] - pos[0]) / period) < 0.02, (leg, free)
    assert phase_distance(free["L1"], free["R1"]) < 0.4  # not the tripod's antiphase
    _, s = run(pos, FAST, 20.0, cfg=ZERO)
    assert len(neighbour_overlap(s)) >= 3
    coupled = phases(pos, FAST, 20.0, after=10.0)
    assert phase_distance(coupled["L1"], coupled["R1"]) == pytest.approx(0.5, abs=0.05)


@pytest.mark.parametrize("off", [("m1_ipsi", "m1_contra", "m1_caudal"), ("m2_ipsi", "m2_contra"),
                                 ("m3_ipsi", "m3_contra")])
def test_each_mechanism_changes_the_gait(off: tuple[str, ...]) -> None:
    pos = [0.1, 0.55, 0.9, 0.3, 0.75, 0.2]
    cfg = dataclasses.replace(CFG, **{name: 0.0 for name in off})
    _, s0 = run(pos, 0.1, 30.0)
    _, s1 = run(pos, 0.1, 30.0, cfg=cfg)
    assert not np.array_equal(s0, s1)


def test_deterministic() -> None:
    pos = [0.3, 0.8, 0.1, 0.5, 0.95, 0.0]
    a, b = run(pos, 0.25, 15.0), run(pos, 0.25, 15.0)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    na, nb = CruseNetwork(positions=pos), CruseNetwork(positions=pos)
    for _ in range(500):
        assert na.step(DT, 0.3) == nb.step(DT, 0.3)


# -- the network and the formulas -----------------------------------------------------------------

def arrows(sender: str, receiver: str) -> set[int]:
    pair = (leg_index(sender), leg_index(receiver))
    return {c.mechanism for c in network() if (c.sender, c.receiver) == pair}


def test_network_is_cruses() -> None:
    for side in "LR":
        assert arrows(f"{side}3", f"{side}2") == {1, 2} == arrows(f"{side}2", f"{side}1")  # rostral
        assert arrows(f"{side}1", f"{side}2") == {1, 3} == arrows(f"{side}2", f"{side}3")  # caudal
        assert arrows(f"{side}1", f"{side}3") == set() == arrows(f"{side}3", f"{side}1")
    for seg in "123":
        assert arrows(f"L{seg}", f"R{seg}") == {1, 2, 3} == arrows(f"R{seg}", f"L{seg}")
    assert arrows("L1", "R2") == set() and arrows("L3", "R2") == set()
    caudal_m1 = [c for c in network() if c.mechanism == 1 and c.caudal]
    assert len(caudal_m1) == 4 and all(c.sender + 2 == c.receiver for c in caudal_m1)
    assert len(network()) == 4 * 2 + 4 * 2 + 6 * 3


def test_mechanism_formulas() -> None:
    net = CruseNetwork(positions=[0.5] * 6)
    l2 = leg_index("L2")
    m1 = Coupling(leg_index("L3"), l2, 1, False)
    m2 = Coupling(leg_index("L3"), l2, 2, False)
    m3 = Coupling(leg_index("L1"), l2, 3, False)
    assert net.shift(m1) == 0.0 and net.shift(m2) == 0.0  # no touch-down yet
    net.swing[leg_index("L3")] = True
    assert net.shift(m1) == -CFG.m1_ipsi and net.shift(m2) == 0.0
    net.swing[leg_index("L3")] = False
    net.since_touchdown[leg_index("L3")] = CFG.m2_window_s / 2
    assert net.shift(m2) == CFG.m2_ipsi
    net.since_touchdown[leg_index("L3")] = CFG.m2_window_s * 1.01
    assert net.shift(m2) == 0.0
    for s, expected in [(1.0, 0.0), (0.5, 0.0), (0.25, 0.5), (0.0, 1.0), (-0.2, 1.0)]:
        net.position[leg_index("L1")] = s  # progress 1 - s; ramp from m3_threshold = 0.5
        assert net.shift(m3) == pytest.approx(CFG.m3_ipsi * expected)
    net.position[:] = 1.0
    net.swing[:] = False
    net.since_touchdown[:] = 0.0  # everyone just touched down: mechanism 2 from all senders
    pep = net.effective_peps()
    assert pep[l2] == pytest.approx(1.0 - CFG.min_stance)  # capped: 0.5 + 0.3 would be past it
    assert pep[leg_index("L3")] == pytest.approx(CFG.m2_contra)  # nobody behind the rear leg
    loose = CruseNetwork(dataclasses.replace(CFG, min_stance=0.0), positions=[1.0] * 6)
    loose.since_touchdown[:] = 0.0
    assert loose.effective_peps()[l2] == pytest.approx(CFG.m2_ipsi + CFG.m2_contra)
    net.since_touchdown[:] = np.inf
    net.position[:] = -0.25  # everyone late in stance: mechanism 3, from in front and across
    pep = net.effective_peps()
    assert pep[leg_index("L1")] == pytest.approx(CFG.m3_contra)  # nobody in front of L1
    assert pep[leg_index("L3")] == pytest.approx(1.0 - CFG.min_stance)


def test_defaults_make_mechanism_1_decisive() -> None:
    most_excitation = 2 * max(CFG.m2_ipsi, CFG.m3_ipsi) + 2 * max(CFG.m2_contra, CFG.m3_contra)
    assert min(CFG.m1_ipsi, CFG.m1_contra, CFG.m1_caudal) - most_excitation > -CFG.posterior_limit


# -- the step cycle -------------------------------------------------------------------------------

def test_stance_moves_back_at_the_commanded_speed_and_swing_returns_to_the_aep() -> None:
    net = CruseNetwork(positions=[1.0, 0.0, 0.6, 0.6, 0.6, 0.6])
    r1 = leg_index("R1")
    cmds = net.step(DT, 0.2)
    assert cmds[r1].swing and not cmds[0].swing  # R1 is at its PEP: lifts at once
    before = cmds[0].target_m
    cmds = net.step(DT, 0.2)
    assert cmds[0].target_m - before == pytest.approx(-0.2 * DT)
    assert cmds[0].velocity_m_s == pytest.approx(-0.2)
    assert cmds[0].target_m == pytest.approx((1.0 - 2 * DT * 0.2 / CFG.stance_length_m - 0.5) * 0.12)
    n = 2
    while net.swing[r1]:
        net.step(DT, 0.2)
        n += 1
    assert (n - 1) * DT == pytest.approx(CFG.swing_duration_s, abs=1.5 * DT)
    assert net.position[r1] == 1.0
    assert net.commands()[r1].phase == 0.0


def test_touch_down_report_ends_a_swing_early_but_not_too_early() -> None:
    net = CruseNetwork(positions=[0.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    net.step(DT, 0.1)
    assert net.swing[0]
    contact = [True] + [False] * 5
    steps = 1
    while net.swing[0]:
        net.step(DT, 0.1, contact)
        steps += 1
    assert steps * DT == pytest.approx(0.5 * CFG.swing_duration_s, abs=1.5 * DT)
    assert 0.3 < net.position[0] < 0.7  # landed half way (min-jerk: half the distance at half time)


def test_stalled_leg_waits_at_the_posterior_limit() -> None:
    # L2 is inhibited by the swinging R2 and L3 (both start at their PEP and lift first).
    net = CruseNetwork(positions=[1.0, 1.0, 0.0, -0.01, -0.02, 1.0])
    for _ in range(30):
        cmds = net.step(DT, 1.0)
        if cmds[leg_index("L2")].stalled:
            break
    cmd = cmds[leg_index("L2")]
    assert cmd.stalled and not cmd.swing and cmd.position == CFG.posterior_limit and cmd.velocity == 0.0


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError):
        CruseNetwork(positions=[2.0] * 6)
    with pytest.raises(ValueError):
        CruseNetwork(positions=[0.5] * 5)
    net = CruseNetwork()
    for dt, v in [(0.0, 0.1), (DT, -0.1), (DT, float("nan"))]:
        with pytest.raises(ValueError):
            net.step(dt, v)


# -- trajectories ---------------------------------------------------------------------------------

FRAME = StepFrame(centre=(0.3, 0.25, -0.2), stance_length_m=0.12, lift_height_m=0.05)


def test_swing_goes_from_liftoff_to_aep_over_a_smooth_arc() -> None:
    p0, v0 = swing_point(FRAME, -0.1, 0.0, 0.3)
    p1, v1 = swing_point(FRAME, -0.1, 1.0, 0.3)
    pm, _ = swing_point(FRAME, -0.1, 0.5, 0.3)
    assert np.allclose(p0, FRAME.point(-0.1)) and np.allclose(p1, FRAME.point(1.0))
    assert np.allclose(p1, [0.36, 0.25, -0.2])  # AEP: half a stance length ahead of the centre
    assert np.allclose(v0, 0.0) and np.allclose(v1, 0.0)
    assert pm[2] == pytest.approx(-0.2 + 0.05)
    zs = [swing_point(FRAME, -0.1, tau, 0.3)[0][2] for tau in np.linspace(0, 1, 101)]
    assert min(zs) >= -0.2 - 1e-12 and max(zs) == pytest.approx(-0.15)
    for tau in np.linspace(0.05, 0.95, 10):  # the velocity is the position's time derivative
        h = 1e-5
        a, _ = swing_point(FRAME, -0.1, tau - h, 0.3)
        b, _ = swing_point(FRAME, -0.1, tau + h, 0.3)
        _, v = swing_point(FRAME, -0.1, tau, 0.3)
        assert np.allclose((b - a) / (2 * h * 0.3), v, rtol=1e-6, atol=1e-9)


def test_stance_is_a_straight_line_on_the_ground() -> None:
    net = CruseNetwork(positions=[1.0] * 6)
    points = []
    for _ in range(20):
        cmd = net.step(DT, 0.3)[0]
        p, v = foot_target(FRAME, cmd, CFG.swing_duration_s)
        points.append(p)
        assert np.allclose(v, [-0.3, 0.0, 0.0])
    pts = np.array(points)
    assert np.allclose(pts[:, 1:], [0.25, -0.2]) and np.allclose(np.diff(pts[:, 0]), -0.3 * DT)
    assert np.allclose(stance_point(FRAME, 0.0, 0.0)[0], [0.24, 0.25, -0.2])  # nominal PEP


def test_foot_target_follows_the_coordinators_swing() -> None:
    net = CruseNetwork(positions=[0.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    for _ in range(25):
        cmd = net.step(DT, 0.3)[0]
        if cmd.swing:
            p, v = foot_target(FRAME, cmd, CFG.swing_duration_s)
            assert p[0] == pytest.approx(FRAME.point(cmd.position)[0])
            assert v[0] == pytest.approx(cmd.velocity_m_s)
            assert p[2] >= -0.2


def test_step_frame_checks() -> None:
    with pytest.raises(ValueError):
        StepFrame(centre=(0, 0, 0), stance_length_m=0.1, lift_height_m=0.05, forward=(1.0, 1.0, 0.0))
    with pytest.raises(ValueError):
        StepFrame(centre=(0, 0, 0), stance_length_m=0.1, lift_height_m=0.05, up=(1.0, 0.0, 0.0))


# -- config ---------------------------------------------------------------------------------------

def test_config_section() -> None:
    assert load_config().hlc.gait == GaitConfig()
    assert load_config(None, ["hlc.gait.m3_ipsi=0.7"]).hlc.gait.m3_ipsi == 0.7
    with pytest.raises(ConfigError, match=r"hlc\.gait\.bogus"):
        load_config(None, ["hlc.gait.bogus=1"])
    with pytest.raises(ConfigError, match="m1_ipsi"):
        load_config(None, ["hlc.gait.m1_ipsi=-1.0"])


# -- the study ------------------------------------------------------------------------------------

def test_study_gait_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main

    assert main(["study", "gait", "--json", "--out", str(tmp_path)]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert (tmp_path / "gait.png").stat().st_size > 10_000
    fast, slow = fig["runs"]["fast"], fig["runs"]["slow"]
    assert fast["mean_swinging"] == pytest.approx(3.0, abs=0.05) and slow["mean_swinging"] < 1.0
    for leg in TRIPOD_B:
        assert phase_distance(fast["phase_vs_L1"][leg], 0.5) < 0.05
    assert fast["neighbour_overlaps"] == [] == slow["neighbour_overlaps"]
    assert all(fast["swing_bars"][leg] for leg in LEGS)
    assert main(["study", "gait"]) == 0
    assert "mean swinging" in capsys.readouterr().out


# ---- the float paths held to the numpy code they replaced, bit for bit -------------------------

def _reference_step(net: CruseNetwork, dt: float, speed: float, contact: list[bool]) -> None:
    """`CruseNetwork.step` as it was on numpy arrays (before the float lists): the reference the
    list version is held to, the same operations on the same state."""
    c = net.cfg
    rate = speed / c.stance_length_m
    net.time += dt
    net.since_touchdown += dt
    for i in range(6):
        if net.swing[i]:
            net.swing_time[i] += dt
            tau = net.swing_time[i] / c.swing_duration_s
            if tau >= 1.0 or (contact[i] and tau >= 0.5):
                profile, _ = min_jerk(tau)
                landed = net.liftoff[i] + (1.0 - net.liftoff[i]) * profile
                net.position[i] = 1.0 if tau >= 1.0 else landed
                net.swing[i] = False
                net.swing_time[i] = 0.0
                net.since_touchdown[i] = 0.0
                net.stance_start[i] = net.position[i]
                net.velocity[i] = 0.0
            else:
                profile, dprofile = min_jerk(tau)
                span = 1.0 - net.liftoff[i]
                net.position[i] = net.liftoff[i] + span * profile
                net.velocity[i] = span * dprofile / c.swing_duration_s
        else:
            moved = net.position[i] - rate * dt
            net.stalled[i] = moved < c.posterior_limit
            net.position[i] = max(moved, c.posterior_limit)
            net.velocity[i] = 0.0 if net.stalled[i] else -rate
    while True:
        pep = np.zeros(6)
        for arrow in net._arrows:
            pep[arrow.receiver] += net.shift(arrow)
        net.pep = np.minimum(pep, 1.0 - c.min_stance)
        over = np.where(~net.swing & (net.position <= net.pep), net.pep - net.position, -np.inf)
        i = int(np.argmax(over))
        if not np.isfinite(over[i]):
            return
        net.swing[i] = True
        net.swing_time[i] = 0.0
        net.liftoff[i] = net.position[i]
        net.stalled[i] = False
        net.velocity[i] = 0.0


STATE = ("position", "velocity", "swing", "liftoff", "swing_time", "since_touchdown", "stance_start",
         "stalled", "pep")


@SETTINGS
@given(positions, st.floats(0.0, 0.5), st.floats(0.002, 0.05),
       st.lists(st.booleans(), min_size=6, max_size=6), st.sampled_from([CFG, ZERO]))
def test_the_list_step_is_the_array_step_to_the_bit(pos: list[float], speed: float, dt: float,
                                                    contact: list[bool], cfg: GaitConfig) -> None:
    """`CruseNetwork.step` (the state as float lists) against the array code it replaced: every
    state array and every command equal, bit for bit, step after step (swings, touch-downs
    early and on time, stalls, several lift-offs at once)."""
    fast, slow = CruseNetwork(cfg, positions=pos), CruseNetwork(cfg, positions=pos)
    for k in range(120):
        touched = contact if k % 7 == 3 else None
        cmds = fast.step(dt, speed, touched)
        _reference_step(slow, dt, speed, touched or [False] * 6)
        for name in STATE:
            assert np.array_equal(getattr(fast, name), getattr(slow, name)), name
        assert cmds == slow.commands() == fast.commands()
        assert np.array_equal(fast.effective_peps(), slow.pep)  # the public PEPs: the same sums
    for cmd in cmds:  # built without __init__ (`cruse._leg_command`): the dataclass's instance all the same
        made = LegCommand(**vars(cmd))
        assert cmd == made and hash(cmd) == hash(made) and repr(cmd) == repr(made)
        fields = dataclasses.fields(LegCommand)
        assert list(vars(cmd)) == [f.name for f in fields]
        assert [type(v).__name__ for v in vars(cmd).values()] == [f.type for f in fields]
        with pytest.raises(dataclasses.FrozenInstanceError):
            cmd.phase = 0.0  # type: ignore[misc]


@SETTINGS
@given(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.0)),
       st.floats(0.01, 0.3), st.floats(0.0, 0.1), st.booleans(), st.floats(-0.3, 1.0),
       st.floats(-0.1, 1.1), st.floats(0.1, 1.0), st.floats(0.0, 2 * np.pi))
def test_foot_position_is_foot_targets_position_to_the_bit(
        centre: tuple[float, float, float], length: float, lift: float, swing: bool, s: float,
        tau: float, duration: float, yaw: float) -> None:
    """`foot_position` (floats) is `foot_target(...)[0]` (arrays) bit for bit, stance and swing,
    for any step axis."""
    forward = (float(np.cos(yaw)), float(np.sin(yaw)), 0.0)
    frame = StepFrame(centre, length, lift, forward=forward)
    cmd = LegCommand(leg="L1", swing=swing, phase=0.0, position=s, velocity=-0.3, target_m=0.0,
                     velocity_m_s=0.0, pep=0.0, swing_progress=tau, liftoff=s, stalled=False)
    want = foot_target(frame, cmd, duration)[0]
    got = foot_position(frame, cmd, duration)
    assert np.array_equal(np.array(got), want) and all(type(v) is float for v in got)
