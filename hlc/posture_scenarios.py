"""The posture-controlled scenarios of `robot3 sim|hlc --scenario`: stand, shove, payload,
airwalk, walk, the steering ones, turn, square, terrain (the contract's names), and teleop.

Each is an `hlc.controller.HlcController` running one behaviour (`hlc.behaviours`), plus what
the LLC must be told at every new session, in this order: GAINS for every joint (K, B from
`[hlc.joints]`), ENABLE of every joint in position + feed-forward, then one PARAM_SET of
coactivation per joint, then the scenario's own parameter sets (the airwalk's set-point
tracking, `[hlc.airwalk]`). ENABLE goes before the parameter sets: 24 of them take about 0.7 s
of transaction round trips at 115200 bps, and the robot would hang limp meanwhile.

A new session (after a watchdog trip, an overrun trip or a link loss: each ends the LLC's
session and vents every valve) re-enters the scenario from the robot's measured state: the
robot has sagged or fallen meanwhile, and a behaviour picking up where it was (a stand target
already at full height, a gait stepping the whole gap at once) would jump. The controller and
the behaviour are built afresh, with time from the first period after the session began, so
every scenario starts by rising from the height it measures (lying: it stands up first; the
walk then stands before it steps). Each re-entry is a row of `recoveries` (the session, the
period, the measured height and tilt), which the HLC daemon logs as an event and reports.

A joint the LLC disabled for its sensor (LLC_STATUS fault bit 3: a pot at a rail, or one that
jumped) leaves the session running but the robot on one joint less, and it falls. The HLC then
re-arms every such joint with one ENABLE (the LLC re-arms a faulted joint given a position mode
again; the healthy ones are untouched) and re-enters the scenario from the measured state, as
after a new session; at most `hlc.recovery.sensor_rearms_per_minute` times in any minute, and
not within `REARM_SPACING_S` of the last (the fault bit the LLC reported before it took the
ENABLE is still in flight). Past the budget the joints stay disabled and a row says so.

`scenario_overrides(name)` is what the scenario needs of the config: of the simulated plant
(shoves, a payload, the body suspended: on hardware the world's business) and of the HLC (the
payload's weight in the posture feed-forward); `robot3 sim` applies them to both processes,
before the user's --set. Pure: no I/O, no clock.

The steering scenarios are the walk's gait under a plan of velocity commands (`hlc.missions`,
from the HLC's estimate: its heading is the gyro's when the robot has one): `turn` (+90 deg in
place, then -90), `square` (a 1 m square: four sides, four +90 deg turns), `terrain` (straight
ahead over `sim.terrain_steps`: the scenario lays two 2 cm steps up and one down unless the
user's --set lays others; the key's own default is no steps). The terrain plan walks until the
rear feet are `TERRAIN_MARGIN_M` past the last step (the course it is asked to cross); its
swinging legs get stiffer joints (`SwingGains`, `TERRAIN_SWING_BANDWIDTH_RAD_S`), which lift the
feet clear of the risers (the walk's soft springs left the rear feet dragging).

`teleop` stands up as the walk does, then walks as a person says: the gait's pilot is a
`hlc.teleop.TeleopPilot` over the scenario's `teleop` input (a `TeleopInput` the shell's sources
offer to: the live view's /cmd_vel, the keyboard, a replayed log), each new arrival taken once,
at the period it is taken; with nothing new the limiter keeps the last one until its timeout,
then stops. Its `records(period)` are the period's `/hlc/cmd_vel` record, which the daemon logs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

from config.schema import GaitConfig, JointGainsConfig, Robot3Config
from hlc.behaviours import GaitBehaviour, PushupBehaviour, StandBehaviour
from hlc.controller import Behaviour, HlcController
from hlc.missions import Mission, Pilot, Segment, square_plan, terrain_plan, turn_plan
from hlc.teleop.holder import TeleopInput
from hlc.teleop.pilot import TeleopPilot
from hlc.teleop.record import CMD_VEL_RECORD, cmd_vel_body
from protocol import catalog as cat
from protocol.params import COACTIVATION_BASE, FF_LEAD_BASE, INTEGRAL_BASE, VELOCITY_FF_BASE
from protocol.session import HlcSession

STEER_SCENARIOS = ("turn", "square", "terrain")
TELEOP = "teleop"
POSTURE_SCENARIOS = ("stand", "shove", "payload", "airwalk", "walk", *STEER_SCENARIOS, TELEOP)
FROM_REST = "sim.rest_s=2.0"  # the robot starts lying on the ground, valves vented
PAYLOAD_KG = 13.6  # 30 lb (seed Figure 10)
SHOVE_N = 40.0  # lateral shove on the body (seed Figure 8: a push by hand; 6 N s, 0.45 m/s)
SHOVE_S = 0.15
SHOVE_EVERY_S = 3.0
SHOVE_FIRST_S = 4.0
# The walking scenarios' swing time: in hlc.gait's 0.3 s (the gait study's) the swinging foot
# trails its path and the robot walks at two thirds of the speed (measured: 0.41 m against 0.64 m
# in 12 s of walking).
SWING_S = 0.5
WALK_SPEED_M_S = 0.08
# the terrain scenario's course (x of the step's edge, the ground's height beyond it): 2 cm up,
# 2 cm up, 2 cm down, 30 cm apart (a stride and a half at the walk's speed: every leg's stroke
# meets at most one edge), the first 13 cm ahead of the front feet (0.22 m ahead of the body)
TERRAIN_STEPS = ((0.35, 0.02), (0.65, 0.04), (0.95, 0.02))
TERRAIN_MARGIN_M = 0.10
# the terrain's swing-phase joint gains (`hlc.joints.swing_bandwidth_rad_s`). Measured over the
# course in 60 s, 2.5-6 rad/s: every one lifts the rear feet 9-20 mm (1 mm without), but only
# 3.0, 3.2 and 4.0 cross all three steps (3.2: done in 60 s, the feet clear 26 / 15 / 15 mm, front
# / middle / rear, against 22 / 9 / 1 without); the others 0 or 1 (3.3 and 3.8 fell): the course
# is decided by where a front foot lands on a riser, which this does not control. Not the other
# gaits' default: at 3.2 the walk drifted 0.163 m/m sideways (0.057) and a turn ended 30.7 deg
# off (docs/ROBOT.md, "Steering")
TERRAIN_SWING_BANDWIDTH_RAD_S = 3.2
# Two LLC_STATUS intervals (8 periods each) and an ENABLE's round trip are under 0.3 s at 115200
# bps: a second later the bit is from a new fault, not the one already re-armed.
REARM_SPACING_S = 1.0


def shove_schedule(duration_s: float = 120.0) -> list[list[float]]:
    """`sim.shoves` rows: alternating +y / -y shoves every SHOVE_EVERY_S from SHOVE_FIRST_S."""
    rows, k = [], 0
    t = SHOVE_FIRST_S
    while t < duration_s:
        rows.append([t, 0.0, SHOVE_N if k % 2 == 0 else -SHOVE_N, 0.0, SHOVE_S])
        t += SHOVE_EVERY_S
        k += 1
    return rows


class PostureScenario:
    """A behaviour under posture control (see the module doc). `make_behaviour` builds the
    behaviour with fresh state, once per session."""

    def __init__(self, cfg: Robot3Config, name: str, make_behaviour: Callable[[], Behaviour],
                 gains: JointGainsConfig | None = None,
                 extra_setup: Sequence[cat.Gains | cat.ParamSet] = (),
                 swing_gains: SwingGains | None = None) -> None:
        self.name = name
        self.cfg = cfg
        self.gains = cfg.hlc.joints if gains is None else gains
        self.swing_gains = swing_gains
        self.extra_setup = tuple(extra_setup)  # after the coactivation: the scenario's own
        self.make_behaviour = make_behaviour
        self.joints = len(cfg.robot.joints)
        self.dt = 1.0 / cfg.llc.pwm_hz
        self.sessions = 0
        self.recoveries: list[dict[str, Any]] = []  # one per re-entry, from its first estimate
        self._recovering: str | None = None  # why the coming re-entry happens
        self._rearms: list[float] = []  # when (s of the run) each sensor-fault re-arm was sent
        self._gave_up = False
        self._session: HlcSession | None = None
        self._setup: list[Any] = []
        self._restart()

    def _restart(self) -> None:
        self.behaviour = self.make_behaviour()
        self.controller = HlcController(self.cfg, self.behaviour)
        self._first: int | None = None
        self._last: list[Any] = []

    def on_session(self, session: HlcSession) -> None:
        self.sessions += 1
        if self.sessions > 1:
            self._restart()
            self._recovering = f"session {self.sessions}"
        g = self.gains
        setup: list[Any] = [
            cat.Gains(txn=0, joint=cat.JOINT_ALL, stiffness=g.stiffness_n_m_rad, damping=g.damping_n_m_s,
                      feedforward=0.0),
            cat.Enable(txn=0, joint_mask=(1 << self.joints) - 1, mode=cat.MODE_POSITION_FF)]
        setup += [cat.ParamSet(txn=0, param_id=COACTIVATION_BASE + j, value=g.coactivation_pct)
                  for j in range(self.joints)]
        setup += self.extra_setup
        self._session, self._setup = session, setup
        if self.swing_gains is not None:  # a new session's LLC starts from the set-up's gains
            self.swing_gains.reset()
        self._feed()

    def _feed(self) -> None:
        """Queue as much of the session's set-up as the session's transaction queue takes (it
        holds `max_pending`; the airwalk's 74 do not fit at once); the rest goes in later
        periods, as answers free room."""
        session = self._session
        while self._setup and session is not None and len(session.transactions) < session.max_pending:
            session.submit(self._setup.pop(0))

    @property
    def setup_pending(self) -> int:
        """Set-up messages of this session not yet queued."""
        return len(self._setup)

    def time_s(self, period: int) -> float:
        if self._first is None:
            self._first = period
        return (period - self._first) * self.dt

    def on_llc_faults(self, period: int, faults: int) -> None:
        """The newest LLC_STATUS's fault bits, every period of a running session: a sensor
        fault is re-armed and the scenario re-entered, within the budget (module doc)."""
        if not faults & cat.FAULT_SENSOR_RANGE or self._session is None:
            return
        t = period * self.dt
        rearms = self._rearms
        if rearms and t - rearms[-1] < REARM_SPACING_S:
            return
        budget = self.cfg.hlc.recovery.sensor_rearms_per_minute
        if sum(1 for r in rearms if t - r < 60.0) >= budget:
            if not self._gave_up:
                self._gave_up = True
                self.recoveries.append({
                    "cause": "sensor fault", "period": period, "gave_up": True,
                    "note": (f"scenario {self.name}: the LLC disabled a joint for its sensor again; "
                             f"{budget} re-arms in the last minute (hlc.recovery.sensor_rearms_per_minute), "
                             "so it stays disabled")})
            return
        try:
            every = (1 << self.joints) - 1
            self._session.submit(cat.Enable(txn=0, joint_mask=every, mode=cat.MODE_POSITION_FF))
        except OverflowError:  # the transaction queue is full (a dying link): the next period
            return
        rearms.append(t)
        del rearms[:-max(budget, 1)]  # only the newest `budget` matter
        self._gave_up = False
        self._restart()
        self._recovering = "sensor fault"

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Any]:
        if self._setup:
            self._feed()
        if sensor is None:
            return self._last  # latest-value state: the last commands again
        self._last = list(self.controller.step(sensor.counts, self.time_s(period), self.dt))
        last, session = self.controller.last, self._session
        if self.swing_gains is not None and session is not None and not self._setup and last is not None:
            self.swing_gains.follow(last.plan.stance, session)
        if self._recovering is not None and self.controller.last is not None:
            self.recoveries.append(self._recovery(period, self._recovering))
            self._recovering = None
        return self._last

    def _recovery(self, period: int, cause: str) -> dict[str, Any]:
        """The re-entry's row: what the first estimate after it measured."""
        last = self.controller.last
        assert last is not None
        e, standing = last.estimate, self.cfg.hlc.stand.height_m
        lying = not (math.isfinite(e.height) and e.height > 0.5 * standing)
        return {"cause": cause, "session": self.sessions, "period": period,
                "height_m": round(float(e.height), 4),
                "roll_deg": round(math.degrees(e.roll), 2), "pitch_deg": round(math.degrees(e.pitch), 2),
                "lying": lying, "phase": last.plan.phase,
                "note": (f"scenario {self.name} re-entered from the measured state ({cause}): body "
                         f"{e.height:.3f} m high"
                         + (", lying: standing up first" if lying else ", rising to the stand first"))}

    def status(self) -> str:
        """One line for a person: phase, estimated height and pose, stance legs."""
        p = self.plan(0)
        if "height" not in p:
            return f"{p['phase']:<12}"
        line = (f"{p['phase']:<12} height {p['height']:.3f} m (target {p['target_height']:.3f})  "
                f"x {p['x']:+.3f} y {p['y']:+.3f} m  "
                f"roll {p['roll_deg']:+5.1f} pitch {p['pitch_deg']:+5.1f} deg  stance {p['stance']}")
        command = p.get("command")  # a pilot's (steering, teleop): what the gait follows
        if isinstance(command, list):
            vx, vy, yaw_rate = command
            line += f"  command vx {vx:+.3f} vy {vy:+.3f} m/s yaw {yaw_rate:+.3f} rad/s"
        return line

    def plan(self, period: int) -> dict[str, object]:
        """For the log: the behaviour's phase, the estimate and the virtual force."""
        last = self.controller.last
        if last is None:
            return {"phase": "waiting"}
        e = last.estimate
        out: dict[str, object] = {
            "phase": last.plan.phase, "t": last.t, "target_height": last.plan.target.height,
            "height": e.height, "x": e.x, "y": e.y, "roll_deg": math.degrees(e.roll),
            "pitch_deg": math.degrees(e.pitch),
            "stance": "".join("1" if s else "0" for s in last.plan.stance),
            "ik_error_max_mm": 1e3 * last.ik_error_max_m,
        }
        if last.posture is not None:
            out["fz"] = float(last.posture.force[2])
            out["cop"] = list(last.posture.cop)
        log_fields = getattr(self.behaviour, "log_fields", None)
        if callable(log_fields):
            out.update(log_fields())
        return out


def bandwidth_stiffness(k_min: float, bandwidth_rad_s: float, b: float, b_p: float) -> float:
    """A joint's spring for a crossover of `bandwidth_rad_s`: its set-point lag (B_p + B) / K at
    most 1 / bandwidth, never softer than `k_min`."""
    return max(k_min, bandwidth_rad_s * (b_p + b))


class SwingGains:
    """A swinging leg's stiffer joints (`hlc.joints.swing_bandwidth_rad_s`): at each lift-off
    the leg's joints get GAINS for the bandwidth, at each touch-down the stance K again. Why:
    under the walk's K = 10 N m/rad a rear CTF (B_p 9.6) trails its set-point by ~1 s, twice
    the 0.5 s swing, so the rear feet rose 1 mm of a 5 cm lift and dragged; stiff throughout
    (the same K in stance) the walk drifted sideways and a turn ended 41 deg off (docs/ROBOT.md,
    "Steering"). Driven by the plan's stance flags alone. A message the session's queue has
    no room for goes the next period."""

    def __init__(self, cfg: Robot3Config, gains: JointGainsConfig, legs: Sequence[str]) -> None:
        b, k = gains.damping_n_m_s, gains.stiffness_n_m_rad
        b_p = cfg.hlc.airwalk.pneumatic_damping_n_m_s
        joints = cfg.robot.joints
        # per leg: (joint, stance K, swing K) of each joint the bandwidth stiffens
        self.joints = tuple(
            tuple((j, k, stiff) for j, joint in enumerate(joints) if joint.name.split(".")[0] == leg
                  if (stiff := bandwidth_stiffness(k, gains.swing_bandwidth_rad_s, b, b_p[j])) > k)
            for leg in legs)
        self.damping = b
        self.stiff = [False] * len(legs)  # what the LLC was last told, per leg

    def reset(self) -> None:
        self.stiff = [False] * len(self.joints)

    def follow(self, stance: Sequence[bool], session: HlcSession) -> None:
        for leg, joints in enumerate(self.joints):
            swinging = not stance[leg]
            if swinging == self.stiff[leg] or len(session.transactions) + len(joints) > session.max_pending:
                continue
            for j, soft, stiff in joints:
                session.submit(cat.Gains(txn=0, joint=j, stiffness=stiff if swinging else soft,
                                         damping=self.damping, feedforward=0.0))
            self.stiff[leg] = swinging


class TeleopScenario(PostureScenario):
    """`teleop` (module doc): `teleop` is the input its pilot reads, shared by every session's
    behaviour (a source outlives a lost link)."""

    def __init__(self, cfg: Robot3Config, make_behaviour: Callable[[TeleopInput], GaitBehaviour],
                 teleop: TeleopInput, swing_gains: SwingGains | None = None) -> None:
        self.teleop = teleop
        super().__init__(cfg, TELEOP, lambda: make_behaviour(teleop), swing_gains=swing_gains)

    @property
    def gait(self) -> GaitBehaviour:
        assert isinstance(self.behaviour, GaitBehaviour)
        return self.behaviour

    @property
    def pilot(self) -> TeleopPilot:
        pilot = self.gait.pilot
        assert isinstance(pilot, TeleopPilot)
        return pilot

    def records(self, period: int) -> list[tuple[str, dict[str, Any]]]:
        """This period's `/hlc/cmd_vel` (after its `commands`): what was taken, what the gait follows."""
        pilot = self.pilot
        body = cmd_vel_body(pilot.started, pilot.pop_taken(), self.gait.limiter, self.teleop.counters())
        return [(CMD_VEL_RECORD, body)]


def scenario_overrides(name: str) -> tuple[str, ...]:
    """What scenario `name` needs of the config (see the module doc)."""
    if name == "shove":
        rows = ",".join(f"[{t:g},{fx:g},{fy:g},{fz:g},{d:g}]" for t, fx, fy, fz, d in shove_schedule())
        return (FROM_REST, f"sim.shoves=[{rows}]")
    if name == "payload":
        return (FROM_REST, f"sim.payload_kg={PAYLOAD_KG}", f"hlc.posture.payload_kg={PAYLOAD_KG}")
    if name == "airwalk":
        return ("sim.suspended=true",)
    if name == "terrain":
        rows = ",".join(f"[{x:g},{h:g}]" for x, h in TERRAIN_STEPS)
        return (FROM_REST, f"sim.terrain_steps=[{rows}]",
                f"hlc.joints.swing_bandwidth_rad_s={TERRAIN_SWING_BANDWIDTH_RAD_S:g}")
    if name in POSTURE_SCENARIOS:
        return (FROM_REST,)
    return ()


def with_gait(cfg: Robot3Config, gait: GaitConfig) -> Robot3Config:
    return dataclasses.replace(cfg, hlc=dataclasses.replace(cfg.hlc, gait=gait))


def build_posture_scenario(name: str, cfg: Robot3Config) -> PostureScenario:
    """The scenario by its contract name (one of POSTURE_SCENARIOS)."""
    from hlc.posture.estimate import reference_footholds
    from kinematics.legs import LegKinematics

    ref = reference_footholds(LegKinematics(cfg.robot))
    st = cfg.hlc.stand
    if name in ("stand", "shove"):
        return PostureScenario(cfg, name, lambda: StandBehaviour(ref, st.height_m, st.rise_s))
    if name == "payload":  # the payload's weight: `hlc.posture.payload_kg` (scenario_overrides)
        return PostureScenario(cfg, name, lambda: PushupBehaviour(ref, st.height_m, st.rise_s))
    if name == "airwalk":
        return _airwalk(cfg, ref)
    if name == "walk" or name in STEER_SCENARIOS or name == TELEOP:
        gait = dataclasses.replace(cfg.hlc.gait, swing_duration_s=SWING_S)

        def gait_behaviour(pilot: Pilot | None) -> GaitBehaviour:
            return GaitBehaviour(ref, gait, WALK_SPEED_M_S, height=st.height_m, posture=True,
                                 start_s=st.rise_s + 1.5, rise_s=st.rise_s, name=name, pilot=pilot,
                                 limits=cfg.hlc.command)

        if name == TELEOP:
            return TeleopScenario(with_gait(cfg, gait), lambda teleop: gait_behaviour(TeleopPilot(teleop)),
                                  TeleopInput(), _swing_gains(cfg))
        plan = _steer_plan(name, cfg, ref)
        return PostureScenario(with_gait(cfg, gait), name,
                               lambda: gait_behaviour(None if plan is None else Mission(cfg.hlc.steer, plan)),
                               swing_gains=_swing_gains(cfg))
    raise ValueError(f"unknown posture scenario {name!r}")


def _swing_gains(cfg: Robot3Config) -> SwingGains | None:
    """The walking scenarios' swing-phase joint gains, if `hlc.joints.swing_bandwidth_rad_s` asks."""
    from kinematics.legs import LegKinematics

    if cfg.hlc.joints.swing_bandwidth_rad_s <= 0.0:
        return None
    return SwingGains(cfg, cfg.hlc.joints, LegKinematics(cfg.robot).legs)


def _steer_plan(name: str, cfg: Robot3Config, ref: Any) -> tuple[Segment, ...] | None:
    """The steering scenario's plan (None: the walk's cruise straight ahead)."""
    steer = cfg.hlc.steer
    if name == "turn":
        return turn_plan(steer)
    if name == "square":
        return square_plan(steer)
    if name == "terrain":
        last = max((x for x, _ in cfg.sim.terrain_steps), default=0.0)
        rear = -float(min(ref[:, 0]))  # the rear feet behind the body's centre
        return terrain_plan(steer, max(last + rear + TERRAIN_MARGIN_M, 0.5))
    return None


def _airwalk(cfg: Robot3Config, ref: Any) -> PostureScenario:
    """Air-walking (`[hlc.airwalk]`): a tripod, positions only, every joint with set-point
    tracking. What it needed (measured, `robot3 sim --scenario airwalk --speed max`): under the
    springs alone the big joints trail their set-points by a time constant B_p / K (a rear
    bc_beta 0.9 s at K = 20: a 1 Hz tripod's rear feet moved 2 cm of their 12) and the worst
    foot was 28.6 mm off its path; the velocity feed-forward B_v = B_p + B removes the lag, the
    integral the offsets the leg's weight leaves; a slower tripod (4 s cycles) what the valves'
    transport delay (25-60 ms, different per joint) does to the path's shape. No Cartesian pull
    on the feet in the air: with its damper even 50 N/m makes the light front legs trip the
    LLC's slip check. K >= 30 does too."""
    air_cfg = cfg.hlc.airwalk
    air = dataclasses.replace(cfg.hlc.gait, swing_duration_s=air_cfg.swing_s, swing_stiffness_n_m=0.0,
                              swing_damping_n_s_m=0.0)
    gains = dataclasses.replace(cfg.hlc.joints, stiffness_n_m_rad=air_cfg.stiffness_n_m_rad)
    b = gains.damping_n_m_s
    extra: list[cat.Gains | cat.ParamSet] = []
    for j, b_p in enumerate(air_cfg.pneumatic_damping_n_m_s):
        k = bandwidth_stiffness(gains.stiffness_n_m_rad, air_cfg.bandwidth_rad_s, b, b_p)
        extra.append(cat.Gains(txn=0, joint=j, stiffness=k, damping=b, feedforward=0.0))
        extra.append(cat.ParamSet(txn=0, param_id=VELOCITY_FF_BASE + j, value=b_p + b))
        if air_cfg.ff_lead_s > 0.0:
            extra.append(cat.ParamSet(txn=0, param_id=FF_LEAD_BASE + j, value=air_cfg.ff_lead_s))
        if air_cfg.integral_per_s > 0.0:
            extra.append(cat.ParamSet(txn=0, param_id=INTEGRAL_BASE + j, value=air_cfg.integral_per_s * k))
    return PostureScenario(with_gait(cfg, air), "airwalk",
                           lambda: GaitBehaviour(ref, air, air_cfg.speed_m_s, height=air_cfg.foot_depth_m,
                                                 posture=False, start_s=0.5, name="airwalk"),
                           gains=gains, extra_setup=extra)
