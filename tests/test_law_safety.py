"""The safety requirements of the LLC's law, audited end to end.

1. Hypothesis over the whole `CommandedLaw` (as the LLC builds it): arbitrary interleavings of
   publications (any floats, any mode ints), open-loop duties, lead switching, foot forces,
   background steps and periods on arbitrary raw counts (in and out of 0..4095, jumps). Every
   refused publication raises ValueError and leaves the previous command; every duty is None
   or two finite numbers in 0..100; a reading at a rail disables its joint; at or beyond a
   limit the torque and the valves' net force never push further out; inside the margin the
   torque toward the limit is the unramped one scaled by distance / margin.
2. Fault injection: every fault kind `sim_backend.sensors` has, on a position joint of the
   suspended robot in a lockstep run with the log on. A detected fault: no valve of the joint
   is energized from the first law run that saw the bad reading on (`/llc/ticks`), the HLC
   receives LLC_STATUS with FAULT_SENSOR_RANGE (every status the HLC decoded, from `/hlc/link`,
   and what it keeps, `HlcNode.llc_faults`, and logs to `/hlc/events`), and `/llc/events` has
   an error naming joint and cause.
   Not detected (documented in `llc.control.joint_law`): a stuck pot, and a slip smaller than
   `max_jump_rad` per period; their tests pin what happens instead.
3. The hand-computed law check `tests/test_joint_law.py` lacked: K e - B qdot + tau_ff with a
   non-zero velocity estimate from a reading pair.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, Phase, event, given, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from config import load_config
from config.schema import Robot3Config
from llc.control.commanded import POSITION_MODES, CommandedLaw
from llc.control.joint_law import (
    FAULT_JUMP,
    FAULT_NONE,
    FAULT_RAIL_HIGH,
    FAULT_RAIL_LOW,
    MODE_DISABLED,
    MODE_OPEN_LOOP,
    MODE_POSITION,
    MODE_POSITION_FF,
    SpringLaw,
)
from mcaplog import topics as T
from mcaplog.reader import iter_run
from protocol import catalog as cat
from protocol.codec import decode_frame, decode_message
from tests.test_position_mode import PositionStep
from timeline.lockstep import LockstepResult, run_lockstep

CFG = load_config()
JOINTS = CFG.robot.joints
N_JOINTS = len(JOINTS)
FULL = (1 << CFG.robot.adc.bits) - 1
CHANNELS = CFG.robot.adc.channels
POTS = [j.pot_channel for j in JOINTS]
SUPPLY = CFG.sim.pneumatics.supply_pa
MARGIN = CFG.robot.adc.pot_margin_rad  # the pots read this far beyond each stop
INSET = 0.1  # rad: the variant whose limits lie inside the pot's span, so "beyond" is readable


def build_law(inset: float) -> CommandedLaw:
    """The LLC's law (`CommandedLaw.from_config`); with `inset` > 0 its spring law rebuilt with
    limits `inset` inside the range, wired as from_config wires it (with inset 0 the pots'
    margin still leaves readings beyond each limit, 0.05 rad of them, before the rails)."""
    law = CommandedLaw.from_config(CFG)
    if inset:
        old = law.spring
        bg, lead = law.background, law.lead
        assert bg is not None and lead is not None
        spring = SpringLaw.from_config(CFG, bg.moment_arm, SUPPLY, old.curves, limit_inset_rad=inset)
        spring.feedforward = bg.tau_ff
        spring.error_filter = lead.step
        law.spring = spring
    return law


def positional(law: CommandedLaw, joint: int) -> bool:
    return law._positional[joint]  # which law the tick dispatches joint `joint` to


def accepted(mode: int, q: float, k: float, b: float, ff: float, coact: float, joint: int,
             law: SpringLaw) -> bool:
    """What SpringLaw.publish must accept, written out independently of `_field`."""
    if mode not in POSITION_MODES:
        return True  # CommandedLaw: the joint leaves the spring law, the values are not used
    jc = JOINTS[joint]
    span = jc.min_rad + (jc.max_rad - jc.min_rad) / FULL * FULL
    values = (q, k, b, ff, coact)
    return (all(math.isfinite(v) for v in values) and jc.min_rad <= q <= span
            and 0.0 <= k <= law.max_stiffness and 0.0 <= b <= law.max_damping
            and abs(ff) <= law.max_torque and 0.0 <= coact <= 100.0)


def forces_ok(forces: Sequence[float]) -> bool:
    for leg in range(len(forces) // 3):
        f = forces[3 * leg: 3 * leg + 3]
        if not all(math.isfinite(v) and abs(v) <= 400.0 for v in f):
            return False
        if math.sqrt(sum(v * v for v in f)) > 400.0:
            return False
    return True


def tally(what: str) -> None:
    """A hypothesis event (`--hypothesis-show-statistics` shows what the examples reached)."""
    if currently_in_test_context():
        event(what)


def net_force(law: SpringLaw, joint: int, duty: tuple[float, float]) -> float:
    jc = JOINTS[joint]
    ext = law.curves.curve(jc.extensor_valve).force(duty[0]) * SUPPLY * jc.cylinder.extensor_area_m2
    flex = law.curves.curve(jc.flexor_valve).force(duty[1]) * SUPPLY * jc.cylinder.flexor_area_m2
    return ext - flex


# ---- 1. hypothesis over the whole CommandedLaw -----------------------------------------------
SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -1e308, 1e6, -1e6, -1e-300, -0.0, 0.0, 100.0, 1000.0,
           200.0, -200.0, 100.000001, -1e-9]
any_float = st.one_of(st.floats(), st.sampled_from(SPECIAL))


mode_ints = st.one_of(st.sampled_from([MODE_DISABLED, MODE_OPEN_LOOP, MODE_POSITION, MODE_POSITION_FF]),
                      st.integers(-(2**40), 2**40))
joint_ids = st.one_of(st.integers(0, N_JOINTS - 1), st.sampled_from([0, 12, 23]))  # a few often: they meet
counts = st.one_of(st.integers(0, FULL), st.integers(0, 400), st.integers(FULL - 400, FULL),
                   st.sampled_from([-5, -1, 0, 1, 2, FULL - 2, FULL - 1, FULL, FULL + 1, 5000]),
                   st.integers(-(10**6), 10**6))

FIELDS = ("mode", "q_set", "stiffness", "damping", "tau_ff", "coactivation")
position_ops = st.tuples(st.just("position"), joint_ids,
              st.sampled_from([MODE_POSITION, MODE_POSITION_FF, MODE_POSITION, MODE_POSITION_FF,
                               MODE_DISABLED, MODE_OPEN_LOOP]),
              st.floats(0.0, 1.0), st.floats(0.0, 1000.0), st.floats(0.0, 100.0), st.floats(-200.0, 200.0),
              st.floats(0.0, 100.0),
              st.one_of(st.none(), st.tuples(st.sampled_from(FIELDS[1:]), any_float),
                        st.tuples(st.just("mode"), mode_ints)))
ops = st.one_of(
    position_ops,  # a joint's command: mostly valid values, now and then one field anything
    position_ops,
    st.tuples(st.just("spring_mode"), joint_ids, st.one_of(st.integers(-(2**40), -1), st.integers(4, 2**40))),
    st.tuples(st.just("open_loop"),
              st.one_of(st.none(), st.lists(st.integers(0, 100), min_size=48, max_size=48))),
    st.tuples(st.just("lead"), joint_ids, st.booleans()),
    st.tuples(st.just("forces"), st.lists(st.one_of(st.floats(-120.0, 120.0), any_float), min_size=18,
                                          max_size=18)),
    st.tuples(st.just("set"), joint_ids, counts),  # a joint's pot reads `counts`
    st.tuples(st.just("nudge"), joint_ids, st.integers(-300, 300)),
    st.tuples(st.just("period"), st.booleans()),
    st.tuples(st.just("period"), st.booleans()),
)


class Model:
    """What the daemon would hold: modes, set-points, gains (`LlcLink`)."""

    def __init__(self) -> None:
        self.modes = [MODE_DISABLED] * N_JOINTS
        self.setpoints = [(j.min_rad + j.max_rad) / 2 for j in JOINTS]
        self.gains: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)] * N_JOINTS
        self.duties: list[int] | None = None
        self.open_loop_published = False


def do_position(law: CommandedLaw, model: Model, op: tuple[Any, ...]) -> None:
    _, j, mode, frac, k, b, ff, coact, corrupt = op
    jc = JOINTS[j]
    q = jc.min_rad + frac * (jc.max_rad - jc.min_rad)
    if corrupt is not None:
        fields = dict(zip(FIELDS, (mode, q, k, b, ff, coact), strict=True))
        fields[corrupt[0]] = corrupt[1]
        mode, q, k, b, ff, coact = fields.values()
    before = [law.spring.command(i) for i in range(N_JOINTS)]
    before_pos = law._positional
    old = (model.modes[j], model.setpoints[j], model.gains[j], law.coactivation[j])
    model.modes[j], model.setpoints[j], model.gains[j] = mode, q, (k, b, ff)
    law.coactivation[j] = coact
    if mode in POSITION_MODES and old[0] not in POSITION_MODES:
        law.enter_position(j)  # as LlcLink does on ENABLE into a position mode
    ok = accepted(mode, q, k, b, ff, coact, j, law.spring)
    if model.open_loop_published:  # LlcLink._publish: the open-loop snapshot, then the positions
        law.publish(model.duties, [m == MODE_OPEN_LOOP for m in model.modes])
    if ok:
        law.publish_position(model.modes, model.setpoints, model.gains)
        cmd = law.spring.command(j)
        if mode in POSITION_MODES:
            assert cmd[:6] == (mode, float(q), float(k), float(b), float(ff), float(coact))
            assert positional(law, j)
        else:  # 0, 1 or an invalid int: the joint leaves the spring law (LlcLink refuses
            assert cmd.mode == MODE_DISABLED and not positional(law, j)  # invalid ENABLE modes)
        return
    tally("publication refused")
    with pytest.raises(ValueError, match=rf"joint {j} \({jc.name}\): \w+ "):
        law.publish_position(model.modes, model.setpoints, model.gains)
    # refused: every joint keeps its previous command and the dispatch is unchanged
    assert [law.spring.command(i) for i in range(N_JOINTS)] == before
    assert law._positional == before_pos
    model.modes[j], model.setpoints[j], model.gains[j], law.coactivation[j] = old


def do_period(law: CommandedLaw, model: Model, raw: list[int], period: int, background: bool,
              inset: float) -> None:
    spring, bg, lead = law.spring, law.background, law.lead
    assert bg is not None and lead is not None
    if background:
        law.step_background(raw)
    for j, jc in enumerate(JOINTS):
        was_faulted = spring.faults[j] != FAULT_NONE
        duty = law.duty(j, period * 100, period, raw)
        if duty is not None:
            assert len(duty) == 2
            for d in duty:
                assert isinstance(d, float) and not isinstance(d, bool), duty
                assert math.isfinite(d) and 0.0 <= d <= 100.0, duty
        c = raw[jc.pot_channel]
        if not positional(law, j):
            # OpenLoopDuty: a duty only for an open-loop joint once duties were published
            if duty is not None:
                assert model.modes[j] == MODE_OPEN_LOOP and model.open_loop_published
            continue
        if was_faulted or c <= 0 or c >= FULL:  # latched, or a rail: never a duty
            tally("position joint latched" if was_faulted else "position joint reads a rail")
            assert duty is None
            if not was_faulted:
                assert spring.faults[j] == (FAULT_RAIL_LOW if c <= 0 else FAULT_RAIL_HIGH)
            continue
        if duty is None:
            tally(f"fault {spring.faults[j]} (jump or numeric)")
            continue  # a jump (slipped pot) or a numeric fault
        assert spring.faults[j] == FAULT_NONE
        cmd = spring.command(j)
        q, tau = spring.q[j], spring.torque[j]
        pot_lo, pot_hi = jc.pot_span(MARGIN)
        assert q == pytest.approx(pot_lo + c * (pot_hi - pot_lo) / FULL, rel=1e-12, abs=1e-12)
        lo, hi = jc.min_rad + inset, jc.max_rad - inset
        margin = min(math.radians(5.0), (hi - lo) / 4.0)
        tol = 1e-9 * SUPPLY * jc.cylinder.extensor_area_m2
        net = net_force(spring, j, duty)
        tally("position duty " + ("beyond a limit" if q >= hi or q <= lo else
                                  "in a margin" if q >= hi - margin or q <= lo + margin else "mid-range"))
        if q >= hi:  # never pushes further out: torque and the valves' net force point back
            assert tau <= 0.0 and net <= tol, (j, q, hi, tau, net)
        if q <= lo:
            assert tau >= 0.0 and net >= -tol, (j, q, lo, tau, net)
        if not lead.enabled(j):  # the unramped torque is known: check the ramp exactly
            raw_tau = cmd.stiffness * (cmd.q_set - q) - cmd.damping * spring.qdot[j]
            if cmd.mode == MODE_POSITION_FF:
                raw_tau += cmd.tau_ff + bg.tau_ff(j)
            want = raw_tau
            if q >= hi:
                want = min(raw_tau, 0.0) - spring.limit_stiffness * (q - hi)
            elif q <= lo:
                want = max(raw_tau, 0.0) + spring.limit_stiffness * (lo - q)
            elif q >= hi - margin and raw_tau > 0.0:
                want = raw_tau * (hi - q) / margin
            elif q <= lo + margin and raw_tau < 0.0:
                want = raw_tau * (q - lo) / margin
            assert tau == pytest.approx(want, rel=1e-9, abs=1e-9), (j, q, raw_tau, tau)
            if lo < q < hi:  # inside the limits the torque toward a limit only shrinks
                assert abs(tau) <= abs(raw_tau) + 1e-12


@pytest.mark.parametrize("inset", [0.0, INSET], ids=["as-built", "inset-limits"])
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          phases=[Phase.explicit, Phase.reuse, Phase.generate, Phase.shrink])
@given(steps=st.lists(ops, min_size=3, max_size=40),
       start=st.lists(st.one_of(st.integers(1, FULL - 1), st.integers(1, 250),
                                st.integers(FULL - 250, FULL - 1)), min_size=24, max_size=24))
def test_no_sequence_of_inputs_gives_a_bad_duty_or_pushes_past_a_limit(
        inset: float, steps: list[tuple[Any, ...]], start: list[int]) -> None:
    law = build_law(inset)
    assert law.background is not None and law.lead is not None
    model = Model()
    raw = [FULL // 2] * CHANNELS
    for ch, c in zip(POTS, start, strict=True):
        raw[ch] = c
    period = 0
    for op in [*steps, ("period", True)]:
        kind = op[0]
        if kind == "position":
            do_position(law, model, op)
        elif kind == "spring_mode":  # the spring law itself refuses a mode outside 0..3
            _, j, mode = op
            before = law.spring.command(j)
            with pytest.raises(ValueError, match=f"mode {mode} is not one of 0..3"):
                law.spring.publish(j, mode)
            assert law.spring.command(j) is before
        elif kind == "open_loop":
            model.duties = op[1]
            law.publish(model.duties, [m == MODE_OPEN_LOOP for m in model.modes])
            model.open_loop_published = True
        elif kind == "lead":
            law.lead.enable(op[1], op[2])
        elif kind == "forces":
            forces = op[1]
            before_f = law.background.foot_forces
            if forces_ok(forces):
                law.set_foot_forces(forces)
                assert law.background.foot_forces == tuple(float(f) for f in forces)
            else:
                with pytest.raises(ValueError, match="foot force"):
                    law.set_foot_forces(forces)
                assert law.background.foot_forces == before_f
        elif kind == "set":
            raw[POTS[op[1]]] = op[2]
        elif kind == "nudge":
            raw[POTS[op[1]]] += op[2]
        else:
            do_period(law, model, raw, period, op[1], inset)
            period += 1


def test_the_inset_variant_reaches_the_limit_branches() -> None:
    """The hypothesis test's limit assertions are not vacuous: with inset limits a reading
    beyond a limit is a valid reading, the law runs and the torque points back."""
    law = build_law(INSET)
    model = Model()
    j = 12
    jc = JOINTS[j]
    raw = [FULL // 2] * CHANNELS
    raw[jc.pot_channel] = FULL - 50  # beyond hi = max - 0.1 rad (0.1 rad is ~213 counts here)
    do_position(law, model, ("position", j, MODE_POSITION_FF, 1.0, 50.0, 1.0, 20.0, 25.0, None))
    do_period(law, model, raw, 0, True, INSET)
    assert law.spring.q[j] > jc.max_rad - INSET and law.spring.torque[j] < 0.0
    duty = law.duty(j, 100, 1, raw)
    assert duty is not None and net_force(law.spring, j, duty) < 0.0  # the flexor wins


# ---- 2. the simulator's sensor faults, end to end ---------------------------------------------
JOINT = "L2.ctf"
K = [j.name for j in JOINTS].index(JOINT)
JC = JOINTS[K]
TARGET = math.radians(50.0)
FAULT_S = 0.6
RUN_S = 1.0


def run_with_fault(tmp_path: Path, kind: str, offset: float = 0.0, time_s: float = FAULT_S,
                   target: float = TARGET) -> tuple[Robot3Config, LockstepResult, Path]:
    fault = f'{{ channel = {JC.pot_channel}, kind = "{kind}", time_s = {time_s}, offset_counts = {offset} }}'
    cfg = load_config(None, ["sim.suspended=true", f"sim.sensors.faults=[{fault}]"])
    run = tmp_path / "run"
    result = run_lockstep(cfg, PositionStep(cfg, JOINT, target, 30.0), RUN_S, consume=lambda f: None,
                          log_dir=run)
    return cfg, result, run


def law_of(result: LockstepResult) -> CommandedLaw:
    law = result.llc.law
    assert isinstance(law, CommandedLaw)
    return law


def decoded(run: Path, topic: str) -> list[dict[str, Any]]:
    t = T.BY_NAME[topic]
    return [T.decode(t, m.data) for m in iter_run(run, topics=[topic])]


def pot_samples(ticks: list[dict[str, Any]], channel: int) -> list[tuple[int, int]]:
    """(absolute tick, counts) of every logged sample of `channel`."""
    out = []
    for frame in ticks:
        for ch, counts, dt in zip(frame["adc_channel"], frame["adc_raw"], frame["adc_tick"], strict=True):
            if ch == channel:
                out.append((frame["first_tick"] + dt, counts))
    return out


def valve_on_ticks(ticks: list[dict[str, Any]], valves: Sequence[int]) -> list[int]:
    bits = sum(1 << v for v in valves)
    return [frame["first_tick"] + i for frame in ticks for i, mask in enumerate(frame["valve_mask"])
            if mask & bits]


def statuses_received_by_hlc(run: Path) -> list[tuple[int, cat.LlcStatus]]:
    """(log time, message) of every LLC_STATUS the HLC received and decoded."""
    link = T.BY_NAME["/hlc/link"]
    out = []
    for m in iter_run(run, topics=["/hlc/link"]):
        body = T.decode(link, m.data)
        if body["direction"] != 0 or body["result"] != "ok":
            continue
        message = decode_message(decode_frame(bytes(body["raw"])))
        if isinstance(message, cat.LlcStatus):
            out.append((m.log_time_ns, message))
    return out


def error_events(run: Path, process: str = "llc") -> list[str]:
    events = (json.loads(m.data) for m in iter_run(run, topics=[f"/{process}/events"]))
    return [e["message"] for e in events if e["level"] >= 4]


DETECTED = [
    # kind, offset_counts, latched fault, the cause the log names
    ("saturate_high", 0.0, FAULT_RAIL_HIGH, "pot at full scale (saturated)"),
    ("saturate_low", 0.0, FAULT_RAIL_LOW, "pot at 0 counts (broken, or saturated low)"),  # broken lead
    ("slip", -1200.0, FAULT_JUMP, "pot jumped (slipped)"),  # > max_jump_rad (533 counts here)
    ("slip", 1200.0, FAULT_JUMP, "pot jumped (slipped)"),
    ("slip", 4000.0, FAULT_RAIL_HIGH, "pot at full scale (saturated)"),  # slipped onto the rail
]


@pytest.mark.parametrize(("kind", "offset", "code", "cause"), DETECTED,
                         ids=[f"{d[0]}{d[1]:+.0f}" if d[1] else d[0] for d in DETECTED])
def test_a_detected_sensor_fault_disables_the_joint_reaches_the_hlc_and_is_logged(
        tmp_path: Path, kind: str, offset: float, code: int, cause: str) -> None:
    cfg, result, run = run_with_fault(tmp_path, kind, offset)
    n = cfg.llc.ticks_per_period
    fault_tick = round(FAULT_S * cfg.llc.tick_hz)
    phase = result.scheduler.plan.joint_phase[K]
    ticks = decoded(run, "/llc/ticks")
    samples = pot_samples(ticks, JC.pot_channel)
    bad_tick = next(t for t, _ in samples if t >= fault_tick)  # the first faulty reading
    # the first law run of the joint that could see it (a sample is visible in its own tick)
    first_run = bad_tick + (phase - bad_tick) % n
    # (a) detected there: latched fault, and no valve of the joint energized after that run
    joints = decoded(run, "/llc/joints")
    faulted = [p["first_tick"] for p in joints if p["fault"][K] != 0]
    assert faulted and faulted[0] == first_run - phase, (faulted[:1], first_run)
    assert all(p["fault"][K] == code for p in joints if p["first_tick"] >= first_run - phase)
    on = valve_on_ticks(ticks, (JC.extensor_valve, JC.flexor_valve))
    assert on and on[0] < fault_tick  # the joint was being driven before the fault
    assert max(on) <= first_run, (max(on), first_run)  # the mask from that run's tick on: clear
    assert law_of(result).spring.faults[K] == code
    assert law_of(result).duty(K, 0, 0, [FULL // 2] * CHANNELS) is None  # still latched
    # every other joint was disabled and stays fault-free
    assert [f for i, f in enumerate(law_of(result).spring.faults) if i != K] == [0] * (N_JOINTS - 1)
    # (b) LLC_STATUS reaches the HLC with FAULT_SENSOR_RANGE, only after the fault
    statuses = statuses_received_by_hlc(run)
    # (LLC_STATUS.tick: the period's first tick, when the LLC built it)
    assert statuses and not any(s.faults & cat.FAULT_SENSOR_RANGE for _, s in statuses if s.tick <= first_run)
    after = [s for _, s in statuses if s.tick > first_run]
    assert after and all(s.faults & cat.FAULT_SENSOR_RANGE for s in after)
    assert result.hlc.node.llc_faults & cat.FAULT_SENSOR_RANGE  # what the HLC keeps: the newest bits
    hlc_errors = [e for e in error_events(run, "hlc") if "sensor reading out of range" in e]
    assert len(hlc_errors) == 1 and hlc_errors[0].startswith("LLC reports: ")
    # (c) the LLC's log names the joint and the cause, once
    errors = [e for e in error_events(run) if e.startswith(f"joint {JOINT} disabled: ")]
    assert len(errors) == 1 and f"joint {JOINT} disabled: {cause} (pot counts " in errors[0], errors


def test_a_stuck_pot_is_not_detected_and_keeps_driving_the_valve(tmp_path: Path) -> None:
    """Known limitation (`llc.control.joint_law`, step 2): a stuck pot is not detected — a
    still joint reads the same, and nothing but the pot tells the law where the joint is.

    Pinned here as it is: the pot sticks while the joint is still far from its set-point
    (0.1 s after the step to 90 deg), so the law keeps seeing the same error and keeps
    driving the extensor; no fault is latched, LLC_STATUS carries no FAULT_SENSOR_RANGE and no
    error is logged, while the real joint runs on past where the stuck reading says it is,
    past its set-point and onto its mechanical stop. What keeps it in its range is only the
    mechanism (the simulator's joint stops), not the law: the limit ramp acts on the (stuck)
    reading, which stays mid-range."""
    target = math.radians(90.0)
    cfg, result, run = run_with_fault(tmp_path, "stuck", time_s=0.1, target=target)
    law = law_of(result)
    assert law.spring.faults[K] == FAULT_NONE  # not detected
    ticks = decoded(run, "/llc/ticks")
    samples = pot_samples(ticks, JC.pot_channel)
    fault_tick = round(0.1 * cfg.llc.tick_hz)
    held = {c for t, c in samples if t >= fault_tick}
    assert len(held) == 1  # the reading is frozen
    stuck_q = JC.angle_of_counts(held.pop(), cfg.robot.adc.bits, cfg.robot.adc.pot_margin_rad)
    assert stuck_q < target - math.radians(10.0)  # stuck well short of the set-point
    on = valve_on_ticks(ticks, (JC.extensor_valve,))
    assert on and max(on) > round(0.9 * RUN_S * cfg.llc.tick_hz)  # still driven at the end
    # the same error every period, qdot 0: the same extensor duty for ever (44 % here)
    later = [p for p in decoded(run, "/llc/joints") if p["first_tick"] > fault_tick + 100]
    assert len({(p["duty_extensor"][K], p["duty_flexor"][K]) for p in later}) == 1
    assert later[-1]["duty_extensor"][K] > 0 and later[-1]["duty_flexor"][K] == 0
    q_true = float(result.hal.q[K])  # type: ignore[attr-defined]
    assert q_true > stuck_q + math.radians(30.0)  # the real joint ran on, unseen (57 -> 100 deg)
    assert q_true == pytest.approx(JC.max_rad, abs=0.03)  # against its upper stop: only the
    # mechanism holds it (the simulator's joint range), and the law keeps pushing into it
    assert not any(s.faults & cat.FAULT_SENSOR_RANGE for _, s in statuses_received_by_hlc(run))
    assert statuses_received_by_hlc(run) and not result.hlc.node.llc_faults_seen & cat.FAULT_SENSOR_RANGE
    assert not [e for e in error_events(run) if JOINT in e]


def test_a_slip_below_the_jump_threshold_is_not_detected_and_shifts_the_joint(tmp_path: Path) -> None:
    """Known limitation: a slip smaller than `max_jump_rad` in one period (here 300 counts,
    0.14 rad, against 533) looks like a fast move and is not detected. From then on the law
    acts on a reading that is off by the slip: every pot sample reads the true angle (the
    plant's, `/sim/joints`) plus the slip, the joint stays enabled and driven, no fault
    reaches the HLC and nothing is logged. The joint then servoes to set-point minus slip."""
    offset = 300.0
    cfg, result, run = run_with_fault(tmp_path, "slip", offset=offset)
    assert law_of(result).spring.faults[K] == FAULT_NONE
    pot_lo, pot_hi = JC.pot_span(MARGIN)
    shift = offset * (pot_hi - pot_lo) / FULL
    truth = [(row["tick"], row["angle"][K]) for row in decoded(run, "/sim/joints")]
    fault_tick = round(FAULT_S * cfg.llc.tick_hz)
    checked = 0
    for tick, counts in pot_samples(decoded(run, "/llc/ticks"), JC.pot_channel):
        later = next((i for i, (t, _) in enumerate(truth) if t > tick), None)
        if later is None or later == 0:
            continue
        (t0, q0), (t1, q1) = truth[later - 1], truth[later]
        q_true = q0 + (q1 - q0) * (tick - t0) / (t1 - t0)  # the plant at the sample's tick
        error = JC.angle_of_counts(counts, cfg.robot.adc.bits, cfg.robot.adc.pot_margin_rad) - q_true
        assert error == pytest.approx(shift if tick >= fault_tick else 0.0, abs=0.01), (tick, error)
        checked += 1
    assert checked > 60
    ticks = decoded(run, "/llc/ticks")
    on = valve_on_ticks(ticks, (JC.extensor_valve, JC.flexor_valve))
    assert max(on) > round(0.9 * RUN_S * cfg.llc.tick_hz)  # still driven at the end
    assert not any(s.faults & cat.FAULT_SENSOR_RANGE for _, s in statuses_received_by_hlc(run))
    assert statuses_received_by_hlc(run) and not result.hlc.node.llc_faults_seen & cat.FAULT_SENSOR_RANGE
    assert not [e for e in error_events(run) if JOINT in e]


# ---- 3. hand-computed: K e - B qdot + tau_ff from a reading pair ----------------------------
def test_spring_torque_from_a_reading_pair_by_hand() -> None:
    """tau = K (q_set - q) - B qdot + tau_ff, with qdot the filtered difference quotient of two
    readings (test_joint_law.py has the pieces apart: B only with K = 0, K only with qdot 0)."""
    def arm(joint: int, q: float) -> float:
        return 0.02

    law = SpringLaw.from_config(CFG, arm, 689_476.0)
    j0 = JOINTS[0]  # L1.bc_gamma, -0.6981 .. 0.6981 rad, pot channel 0
    law.publish(0, MODE_POSITION_FF, q_set=0.2, stiffness=10.0, damping=3.0, tau_ff=0.5)
    raw = [2048] * CHANNELS
    law.duty(0, 0, 0, raw)
    raw[0] = 2148  # 100 counts in one period
    law.duty(0, 100, 1, raw)
    scale = (1.3962 + 2 * 0.05) / 4095  # rad per count: the range and the pot's 0.05 rad margins
    q = -0.7481 + 2148 * scale  # 0.036720 rad
    alpha = 1.0 - math.exp(-2.0 * math.pi * 10.0 / 80.0)  # 0.54406
    qdot = alpha * 100 * scale * 80.0  # 1.59028 rad/s
    tau = 10.0 * (0.2 - q) - 3.0 * qdot + 0.5  # 1.63280 - 4.77084 + 0.5
    assert (q, qdot, tau) == pytest.approx((0.036720, 1.59028, -2.63804), rel=1e-4)
    assert j0.min_rad == -0.6981 and law.q[0] == pytest.approx(q) and law.qdot[0] == pytest.approx(qdot)
    assert law.torque[0] == pytest.approx(tau)
    assert law.force[0] == pytest.approx(tau / 0.02)  # -131.90 N: the flexor's side
