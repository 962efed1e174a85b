"""`robot3 bench sim`: the main job's workload in lockstep, and where each simulated millisecond goes.

The pinned figure, `realtime_factor`, is simulated seconds per wall second of what `robot3 sim
--speed max --log DIR` runs by default: the `walk` scenario (standing up from rest, then the
Cruse gait under posture control, the run-time strain-energy IK, the LLC's spring law and
feed-forward), the `sim` plant, the emulated 115200 bps line and the full log — through the
same code (`timeline.lockstep.run_lockstep`, the scenario `robot3 sim` builds, the config it
sets for it, its figures' judge). Median of the repeats; each repeat also runs the walk without
the log, and the open-loop valve sweep with it (`sweep_realtime_factor`: no HLC controller, no
spring law — the old workload of this bench, kept as a row).

Where the time goes: one more run, instrumented (`Stopwatch`: timed wrappers around the named
methods, for that run only), so the instrumentation does not slow the pinned figure. Each
bucket is exclusive — a method's time minus the time of the instrumented calls inside it — so
the buckets add up to the run's wall time (`unaccounted`: the rest, the loop between them);
each is reported as µs per simulated millisecond. The plant and the tick are called several
times a tick, so the stopwatch's own cost per call would be a third of some buckets:
`us_per_sim_ms` has it taken out of each bucket (`us_per_sim_ms_uncorrected` keeps the raw
ones), at its cost on an empty method measured in the same command (`wrapper_cost`, about
0.7 µs). In the workload a timed call costs more than in that warm loop (caches; about twice,
from the instrumented run's excess over the pinned ones), so the correction is a lower bound:
`breakdown_realtime_factor` (the instrumented run less the subtracted cost) stays below the
pinned figure, and the buckets of many calls (the plant's scheduling, the tick loop) still
carry some of the stopwatch.
"""

from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from config import Robot3Config
from hlc.scenarios import Scenario

WORKLOAD = "walk"
WORKLOAD_TEXT = ("the walk scenario as `robot3 sim --speed max --log DIR` runs it: stand up from rest, "
                 "then the Cruse gait under posture control, tracker IK, the LLC's spring law, the sim "
                 "plant, the emulated line and the full log")


@dataclass
class _Bucket:
    seconds: float = 0.0  # exclusive: minus the time of the timed calls inside
    calls: int = 0
    inner_calls: int = 0  # timed calls made from inside this bucket's calls


@dataclass
class Stopwatch:
    """Exclusive time per bucket of the wrapped methods (see the module doc). One thread."""

    buckets: dict[str, _Bucket] = field(default_factory=dict)
    top_calls: int = 0  # timed calls made from outside every timed call
    _stack: list[list[float]] = field(default_factory=list)  # [child seconds, child calls] per active call

    def wrap(self, bucket: str, method: Callable[..., Any]) -> Callable[..., Any]:
        slot = self.buckets.setdefault(bucket, _Bucket())
        stack, clock = self._stack, time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            frame = [0.0, 0]
            stack.append(frame)
            t0 = clock()
            try:
                return method(*args, **kwargs)
            finally:
                spent = clock() - t0
                stack.pop()
                slot.seconds += spent - frame[0]
                slot.calls += 1
                slot.inner_calls += int(frame[1])
                if stack:
                    stack[-1][0] += spent
                    stack[-1][1] += 1
                else:
                    self.top_calls += 1

        return timed

    @contextmanager
    def patched(self, targets: list[tuple[str, type, str]]) -> Iterator[None]:
        """Each (bucket, class, method name) wrapped for the duration, then restored."""
        saved = []
        try:
            for bucket, cls, name in targets:
                original = cls.__dict__[name]
                saved.append((cls, name, original))
                setattr(cls, name, self.wrap(bucket, original))
            yield
        finally:
            for cls, name, original in reversed(saved):
                setattr(cls, name, original)


@dataclass(frozen=True)
class WrapperCost:
    """What one timed call adds, in seconds: `inside` lands in the called method's own bucket
    (between its two clock reads), `outside` in the caller's (the wrapper's entry and exit)."""

    inside: float
    outside: float


def wrapper_cost(calls: int = 50_000, repeats: int = 5) -> WrapperCost:
    """The stopwatch's own cost per timed call, measured on an empty method in a timed caller
    against the same loop unwrapped (the median of `repeats`): what the breakdown subtracts, so
    that a bucket of many cheap calls (the plant is called twice a tick) reports its methods,
    not the instrumentation."""
    def empty() -> None:
        pass

    def loop(method: Callable[[], None]) -> None:
        for _ in range(calls):
            method()

    inside, outside = [], []
    for _ in range(repeats):
        watch = Stopwatch()
        timed_empty = watch.wrap("callee", empty)
        watch.wrap("caller", loop)(timed_empty)
        t0 = time.perf_counter()
        loop(empty)
        bare = (time.perf_counter() - t0) / calls  # the loop and the empty call itself
        callee = watch.buckets["callee"].seconds / calls
        caller = watch.buckets["caller"].seconds / calls
        inside.append(max(0.0, callee - bare / 2))  # about half the bare call is inside the clocks
        outside.append(max(0.0, caller - bare / 2))
    return WrapperCost(statistics.median(inside), statistics.median(outside))


def corrected_seconds(watch: Stopwatch, cost: WrapperCost) -> dict[str, float]:
    """Each bucket's exclusive seconds less the stopwatch's own cost in it: `inside` per call
    of its own, `outside` per timed call made from inside it."""
    return {name: max(0.0, b.seconds - b.calls * cost.inside - b.inner_calls * cost.outside)
            for name, b in watch.buckets.items()}


def breakdown_targets() -> list[tuple[str, type, str]]:
    """The methods each bucket times (the classes are imported here: only when asked)."""
    from hlc.controller import HlcController
    from hlc.daemon import HlcDaemon
    from hlc.ik.tracker import BodyIK
    from hlc.posture.estimate import BodyEstimator
    from hlc.posture.foot_forces import PostureController
    from llc.control.commanded import CommandedLaw
    from llc.daemon import LlcLink, LlcLog
    from llc.runner import TickLoop
    from llc.scheduler import TickScheduler
    from mcaplog.recorders import HlcRecorder, LlcRecorder, SimRecorder, _Recorder
    from sim_backend.mechanics import Mechanics
    from sim_backend.pneumatics import Pneumatics
    from sim_backend.sim_hal import SimHal
    from timeline.driver import Timeline

    targets = [
        ("plant.air", Pneumatics, "advance"), ("plant.valve_edges", Pneumatics, "set_valves"),
        ("plant.mujoco", Mechanics, "step"), ("plant.sensors", SimHal, "_do_read"),
        ("plant.truth", SimHal, "_record_truth"), ("plant.schedule", SimHal, "_advance"),
        ("plant.schedule", SimHal, "_do_write"),
        ("llc.scheduler", TickScheduler, "step_taken"), ("llc.law", CommandedLaw, "duty"),
        ("llc.tick_loop", TickLoop, "run"),
        ("llc.link", LlcLink, "step_period"), ("llc.link", LlcLink, "take_arrivals"),
        ("llc.link", LlcLink, "send_sensor_frames"), ("llc.link", LlcLink, "receive"),
        ("hlc.estimate", BodyEstimator, "step"), ("hlc.estimate", BodyEstimator, "step_padded"),
        ("hlc.posture", PostureController, "step"),
        ("hlc.ik", BodyIK, "solve"), ("hlc.gait_and_rest", HlcController, "step"),
        ("hlc.node_and_link", HlcDaemon, "step"), ("hlc.node_and_link", HlcDaemon, "receive"),
        ("log", LlcLog, "drain"), ("timeline", Timeline, "run_period"),
    ]
    for cls in (_Recorder, LlcRecorder, HlcRecorder, SimRecorder):
        for name in ("link_frame", "event", "json", "frame", "status", "take", "command", "state", "truth"):
            if name in cls.__dict__:
                targets.append(("log", cls, name))
    return targets


def walk_run(cfg: Robot3Config, seconds: float, log_dir: Path | None, scenario_name: str = WORKLOAD,
             pin_cpu: bool = True) -> tuple[float, dict[str, Any]]:
    """One lockstep run of `scenario_name` as `robot3 sim --speed max` runs it: (realtime factor,
    its figures). `pin_cpu`: as `run_lockstep`'s (False for `robot3 sweep`'s workers)."""
    from hlc.judges import judge_for
    from hlc.posture_scenarios import PostureScenario
    from timeline.lockstep import run_lockstep
    from tools.hlc_cmd import build_scenario

    scenario: Scenario = build_scenario(scenario_name, None, cfg)
    judge = judge_for(scenario) if isinstance(scenario, PostureScenario) and cfg.llc.hal == "sim" else None
    result = run_lockstep(cfg, scenario, seconds, consume=_discard, log_dir=log_dir,
                          observe=None if judge is None else judge.observe, pin_cpu=pin_cpu)
    return result.ticks / cfg.llc.tick_hz / result.wall_s, ({} if judge is None else judge.figures())


def bench_sim(cfg_for: Callable[[str], Robot3Config], seconds: float, repeats: int) -> dict[str, Any]:
    """`cfg_for(scenario)`: the config `robot3 sim` would run that scenario on (the user's, with
    what the scenario needs)."""
    walk_cfg, sweep_cfg = cfg_for(WORKLOAD), cfg_for("valve-sweep")
    factors, plain, sweep = [], [], []
    figures: dict[str, Any] = {}
    base = Path(tempfile.mkdtemp(prefix="robot3-bench-sim-"))
    try:
        for i in range(repeats):
            factor, figures = walk_run(walk_cfg, seconds, base / f"walk{i}")
            factors.append(factor)
            plain.append(walk_run(walk_cfg, seconds, None)[0])
            sweep.append(walk_run(sweep_cfg, seconds, base / f"sweep{i}", "valve-sweep")[0])
        cost = wrapper_cost()
        watch = Stopwatch()
        with watch.patched(breakdown_targets()):
            t0 = time.perf_counter()
            walk_run(walk_cfg, seconds, base / "instrumented")
            wall = time.perf_counter() - t0
    finally:
        shutil.rmtree(base, ignore_errors=True)
    sim_ms = seconds * 1000.0
    calls = sum(b.calls for b in watch.buckets.values())
    overhead = calls * (cost.inside + cost.outside)  # the stopwatch's own share of `wall`
    raw = {name: b.seconds for name, b in watch.buckets.items()}
    spent = corrected_seconds(watch, cost)
    unaccounted = max(0.0, wall - overhead - sum(spent.values()))  # less the top calls' outside

    def per_sim_ms(seconds_by_bucket: dict[str, float], rest: float) -> dict[str, float]:
        table = {name: round(s / sim_ms * 1e6, 1) for name, s in sorted(seconds_by_bucket.items())}
        table["unaccounted"] = round(rest / sim_ms * 1e6, 1)
        return table

    per_ms = per_sim_ms(spent, unaccounted)
    groups: dict[str, float] = {}
    for name, value in per_ms.items():
        group = name.split(".")[0]
        groups[group] = round(groups.get(group, 0.0) + value, 1)
    median = statistics.median(factors)
    return {
        "realtime_factor": median,
        "realtime_factors": factors,
        "workload": WORKLOAD,
        "workload_text": WORKLOAD_TEXT,
        "realtime_factor_without_log": statistics.median(plain),
        "realtime_factors_without_log": plain,
        "sweep_realtime_factor": statistics.median(sweep),
        "sweep_realtime_factors": sweep,
        "seconds_per_run": seconds,
        "hal": walk_cfg.llc.hal,
        "pulse_scheme": walk_cfg.llc.pulse_scheme,
        "ik_runtime": walk_cfg.hlc.ik.runtime,
        "logging": True,
        "figures": figures,
        "us_per_sim_ms": per_ms,
        "us_per_sim_ms_by_part": groups,
        "us_per_sim_ms_uncorrected": per_sim_ms(raw, wall - sum(raw.values())),
        "stopwatch_us_per_call": {"inside": round(cost.inside * 1e6, 3),
                                  "outside": round(cost.outside * 1e6, 3), "calls": calls},
        "instrumented_wall_s": round(wall, 3),
        "instrumented_realtime_factor": round(seconds / wall, 3),
        "breakdown_realtime_factor": round(seconds / (wall - overhead), 3),
    }


def _discard(frame: object) -> None:
    pass
