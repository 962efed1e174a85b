"""Teleop's cores (hlc/teleop/): the command holder (newest arrival, sequence numbers, counters),
what is refused, the pilot that takes each arrival once, the one timeout (the velocity
command's, in the teleop scenario's gait), the keyboard's keys and commands, the config table,
the /hlc/cmd_vel record; and the keyboard shell on a pipe and on a pseudo-terminal."""

from __future__ import annotations

import contextlib
import math
import os
import pty
import termios
import threading
import time
from collections.abc import Callable, Iterator

import pytest
from hypothesis import given
from hypothesis import strategies as st

from config import ConfigError, load_config
from config.schema import TeleopConfig
from hlc.command import STOP, VelocityCommand
from hlc.posture.estimate import BodyEstimate
from hlc.posture_scenarios import TeleopScenario, build_posture_scenario, scenario_overrides
from hlc.teleop import (
    KeyboardTeleop,
    TeleopInput,
    TeleopPilot,
    command_problem,
    key_to_command,
    parse_keys,
    taken_command,
)
from hlc.teleop.keyboard import REPEATS_PER_TIMEOUT
from mcaplog import topics as T

CFG = TeleopConfig()
FORWARD = VelocityCommand(0.05, 0.0, 0.0)
TIMEOUT_S = load_config().hlc.command.timeout_s
REPEAT_S = TIMEOUT_S / REPEATS_PER_TIMEOUT
EST = BodyEstimate(0.0, 0.0, 0.2, 0.0, 0.0, 0.0)


# ---- config ------------------------------------------------------------------------------------

def test_the_packaged_config_has_the_contract_timeout() -> None:
    cfg = load_config()
    assert cfg.hlc.command.timeout_s == 0.5  # the velocity command's, for every source
    assert cfg.hlc.teleop == TeleopConfig()  # robot3.toml states the defaults the code has


@pytest.mark.parametrize(("override", "reason"), [
    ("hlc.teleop.key_speed_step_m_s=0", "key_speed_step_m_s must be above 0"),
    ("hlc.teleop.key_max_yaw_rad_s=3", "key_max_yaw_rad_s must be above 0, at most 2"),
    ("hlc.teleop.key_speed_step_m_s=0.2", "must not exceed key_max_speed_m_s"),
])
def test_bad_teleop_values_are_refused_naming_the_table(override: str, reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(None, [override])
    assert info.value.key == "hlc.teleop" and reason in info.value.reason, str(info.value)


def test_unknown_teleop_keys_are_refused() -> None:
    with pytest.raises(ConfigError) as info:
        load_config(None, ["hlc.teleop.timeout=0.5"])
    assert info.value.key == "hlc.teleop.timeout" and "unknown key" in info.value.reason


# ---- the holder ----------------------------------------------------------------------------------

def test_the_holder_keeps_the_newest_arrival_with_its_time_source_and_number() -> None:
    teleop = TeleopInput()
    assert teleop.latest() is None
    assert teleop.offer(FORWARD, 10.0, "live")
    first = teleop.latest()
    assert first is not None
    assert (first.command, first.t_s, first.source, first.seq) == (FORWARD, 10.0, "live", 1)
    assert teleop.offer(FORWARD, 10.1, "live")  # the same command again is a new arrival
    assert teleop.latest() == type(first)(FORWARD, 10.1, "live", 2)
    turn = VelocityCommand(0.0, 0.0, 0.2)
    teleop.offer(turn, 99.0, "keyboard")  # the holder has no timeout: however late, it is the newest
    latest = teleop.latest()
    assert latest is not None and (latest.command, latest.source, latest.seq) == (turn, "keyboard", 3)
    assert teleop.counters().accepted == 3


def test_an_older_arrival_does_not_replace_a_newer_command() -> None:
    teleop = TeleopInput()
    teleop.offer(FORWARD, 5.0, "live")
    assert teleop.offer(VelocityCommand(-0.05, 0.0, 0.0), 4.9, "keyboard")  # taken, but older
    latest = teleop.latest()
    assert latest is not None and (latest.command, latest.seq) == (FORWARD, 1)
    assert teleop.counters().accepted == 2


@pytest.mark.parametrize("bad", [
    VelocityCommand(math.nan, 0.0, 0.0), VelocityCommand(0.0, math.inf, 0.0),
    VelocityCommand(0.0, 0.0, -math.inf), VelocityCommand(10.1, 0.0, 0.0), VelocityCommand(8.0, 8.0, 0.0),
    VelocityCommand(0.0, 0.0, 20.5),
])
def test_malformed_commands_are_refused_counted_and_never_stored(bad: VelocityCommand) -> None:
    teleop = TeleopInput()
    teleop.offer(FORWARD, 1.0, "live")
    assert command_problem(bad) is not None
    assert teleop.offer(bad, 1.1, "live") is False
    latest, counts = teleop.latest(), teleop.counters()
    assert latest is not None and (latest.command, latest.seq) == (FORWARD, 1)  # the good one holds
    assert (counts.accepted, counts.refused, counts.bad_messages) == (1, 1, 0)
    assert counts.last_problem.startswith("live: ")


def test_fast_is_not_malformed() -> None:
    # clamping is the velocity command's: the holder passes anything sane on as it is
    assert command_problem(VelocityCommand(3.0, -2.0, 10.0)) is None
    teleop = TeleopInput()
    assert teleop.offer(VelocityCommand(3.0, -2.0, 10.0), 0.0, "replay")
    latest = teleop.latest()
    assert latest is not None and latest.command == VelocityCommand(3.0, -2.0, 10.0)


def test_bad_messages_are_counted_with_their_reason() -> None:
    teleop = TeleopInput()
    teleop.bad_message("live: not JSON")
    counts = teleop.counters()
    assert (counts.bad_messages, counts.last_problem, teleop.latest()) == (1, "live: not JSON", None)


def test_offers_from_threads_are_all_counted() -> None:
    teleop = TeleopInput()

    def source(sign: float) -> None:
        for i in range(2000):
            teleop.offer(VelocityCommand(sign * 0.01, 0.0, 0.0), float(i), "live")

    threads = [threading.Thread(target=source, args=(s,)) for s in (1.0, -1.0)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    latest = teleop.latest()
    assert teleop.counters().accepted == 4000
    assert latest is not None and abs(latest.command.vx) == 0.01 and latest.t_s == 1999.0
    assert latest.seq <= 4000


# ---- the pilot -------------------------------------------------------------------------------------

def test_the_pilot_takes_each_new_arrival_once_and_not_what_came_before_the_gait() -> None:
    teleop = TeleopInput()
    pilot = TeleopPilot(teleop)
    teleop.offer(FORWARD, 0.0, "live")  # while the robot stood up
    assert pilot.command(0.0, EST) is None  # the gait's first period: noted, not followed
    assert pilot.command(0.0125, EST) is None and pilot.pop_taken() is None
    teleop.offer(FORWARD, 1.0, "live")  # the same command again: a new arrival
    assert pilot.command(0.025, EST) == FORWARD
    assert pilot.command(0.0375, EST) is None  # once
    taken = pilot.pop_taken()
    assert taken is not None and (taken.seq, taken.source) == (2, "live") and pilot.pop_taken() is None
    turn, left = VelocityCommand(0.0, 0.0, 0.2), VelocityCommand(0.0, 0.03, 0.0)
    teleop.offer(turn, 2.0, "live")
    teleop.offer(left, 2.01, "keyboard")  # two within a period: the newest is taken
    assert pilot.command(0.05, EST) == left and pilot.taken == 2


@given(st.lists(st.integers(0, 3), min_size=1, max_size=40))
def test_the_pilot_returns_exactly_the_periods_something_arrived_in(arrivals: list[int]) -> None:
    teleop = TeleopInput()
    pilot = TeleopPilot(teleop)
    pilot.command(0.0, EST)
    for period, n in enumerate(arrivals, start=1):
        for k in range(n):
            teleop.offer(VelocityCommand(0.001 * period, 0.0, 0.001 * k), float(period), "live")
        got = pilot.command(period * 0.0125, EST)
        assert got == (None if n == 0 else VelocityCommand(0.001 * period, 0.0, 0.001 * (n - 1)))
    assert pilot.taken == sum(1 for n in arrivals if n)


def _teleop_gait() -> TeleopScenario:
    cfg = load_config(None, list(scenario_overrides("teleop")))
    scenario = build_posture_scenario("teleop", cfg)
    assert isinstance(scenario, TeleopScenario)
    return scenario


def test_the_teleop_gait_follows_arrivals_and_stops_after_the_limiter_s_timeout() -> None:
    scenario = _teleop_gait()
    gait, teleop, dt = scenario.gait, scenario.teleop, scenario.dt
    turn = VelocityCommand(0.0, 0.0, 0.15)
    start = round(gait.start_s / dt)
    last_offer = start + 120  # 1.4 s of 10 Hz after the first
    outputs, timed_out = [], []
    for period in range(last_offer + 160):  # the timeout (40 periods), the ramp down (60), still
        t = period * dt
        if start + 8 <= period <= last_offer and period % 8 == 0:  # 10 Hz, as the Teleop panel
            teleop.offer(turn, t, "live")
        gait.plan(t, EST)
        outputs.append(gait.limiter.current)
        timed_out.append(gait.limiter.timed_out)
    assert outputs[start - 1] == STOP  # standing: nothing followed
    assert outputs[last_offer] == turn  # ramped up (0.15 rad/s at 0.2 rad/s^2: 0.75 s) and held
    lapse = timed_out.index(True)
    periods = round(TIMEOUT_S / dt)  # 0.5 s after the last take, to the period (float time)
    assert periods <= lapse - last_offer <= periods + 1
    assert outputs[lapse - 1] == turn and outputs[lapse].yaw_rate < turn.yaw_rate  # then it ramps down
    assert outputs[-1] == STOP and gait.limiter.timeouts == 1
    assert scenario.pilot.taken == (last_offer - start - 8) // 8 + 1


# ---- the /hlc/cmd_vel record -------------------------------------------------------------------

def test_the_record_fits_its_schema_and_gives_back_the_taken_command() -> None:
    topic = T.BY_NAME["/hlc/cmd_vel"]
    assert (topic.process, topic.message_encoding) == ("hlc", "json")
    scenario = _teleop_gait()
    [(name, before)] = scenario.records(0)
    assert name == "/hlc/cmd_vel"
    assert (before["walking"], before["taken"], before["source"], before["seq"]) == (False, False, "none", -1)
    assert before["timed_out"] is False
    assert taken_command(before) is None
    teleop, gait = scenario.teleop, scenario.gait
    command = VelocityCommand(0.04, -0.01, 0.2)
    teleop.offer(VelocityCommand(math.nan, 0.0, 0.0), 1.0, "live")
    teleop.bad_message("x")
    start = round(gait.start_s / scenario.dt)
    gait.plan(start * scenario.dt, EST)  # the gait's first period
    teleop.offer(command, 1.0, "keyboard")
    gait.plan((start + 1) * scenario.dt, EST)
    [(_, body)] = scenario.records(start + 1)
    assert set(body) == set(topic.json_schema["properties"])  # type: ignore[index]
    assert T.decode(topic, T.encode_json(topic, body)) == body  # validates against the schema
    out = gait.limiter.current
    assert 0.0 < out.yaw_rate < command.yaw_rate  # the limiter ramps towards it
    assert body == {"walking": True, "taken": True, "seq": 1, "source": "keyboard",
                    "vx": 0.04, "vy": -0.01, "yaw_rate": 0.2,
                    "output_vx": out.vx, "output_vy": out.vy, "output_yaw_rate": out.yaw_rate,
                    "timed_out": False, "commands_refused": 0, "commands_clamped": 0, "command_timeouts": 0,
                    "accepted": 1, "refused": 1, "bad_messages": 1}
    assert taken_command(body) == command
    [(_, after)] = scenario.records(start + 2)  # taken once: the next period's record says nothing new
    assert after["taken"] is False


# ---- keys ------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("data", "keys"), [
    (b"wasd", ["w", "a", "s", "d"]),
    (b"WQ e", ["w", "q", "space", "e"]),
    (b"\x1b[A\x1b[B\x1b[C\x1b[D", ["up", "down", "right", "left"]),
    (b"\x1bOA\x1bOD", ["up", "left"]),  # application cursor mode
    (b"\x1b[1;2C\x1b[1;2D", ["shift+right", "shift+left"]),
    (b"\x1b[1;5C", ["unknown"]),  # ctrl-right: not ours
    (b"\x1b[5~x", ["unknown", "x"]),  # page up
    (b"\x1bw", ["escape", "w"]),  # alt-w
    (b"\x1b[\x1b[A", ["unknown", "up"]),  # a broken sequence, then a good one
    (b"\x01\xc3\xa9", ["unknown", "unknown", "unknown"]),
])
def test_parse_keys(data: bytes, keys: list[str]) -> None:
    assert parse_keys(data) == (keys, b"")


def test_a_sequence_split_across_reads_is_continued() -> None:
    keys, rest = parse_keys(b"w\x1b[1;")
    assert (keys, rest) == (["w"], b"\x1b[1;")
    assert parse_keys(rest + b"2D") == (["shift+left"], b"")
    assert parse_keys(b"\x1b") == ([], b"\x1b")
    assert parse_keys(b"\x1b", final=True) == (["escape"], b"")  # nothing followed: the key itself
    assert parse_keys(b"\x1bO", final=True) == (["escape", "o"], b"")


def test_an_endless_sequence_is_noise_not_a_key_still_arriving() -> None:
    keys, rest = parse_keys(b"\x1b[" + b"1;" * 20)
    assert keys == ["unknown"] and rest == b""


@given(st.binary(max_size=64), st.integers(0, 64))
def test_any_bytes_parse_the_same_however_they_are_split(data: bytes, cut: int) -> None:
    whole, rest_whole = parse_keys(data)
    first, rest = parse_keys(data[:cut])
    second, rest_after = parse_keys(rest + data[cut:])
    assert (first + second, rest_after) == (whole, rest_whole)
    assert parse_keys(rest_whole, final=True)[1] == b""


def _press(keys: str | list[str], start: VelocityCommand = STOP) -> VelocityCommand:
    cmd = start
    for key in keys:
        cmd = key_to_command(key, cmd, CFG)
    return cmd


def test_keys_step_the_command() -> None:
    assert _press("ww") == VelocityCommand(0.02, 0.0, 0.0)
    assert _press(["up", "up", "up", "down"]) == VelocityCommand(0.02, 0.0, 0.0)
    assert _press("a") == VelocityCommand(0.0, 0.0, 0.05)  # yaw left is positive
    assert _press(["right", "d"]) == VelocityCommand(0.0, 0.0, -0.1)
    assert _press(["q", "shift+left", "e"]) == VelocityCommand(0.0, 0.01, 0.0)  # sideways left positive
    assert _press(["shift+right"]) == VelocityCommand(0.0, -0.01, 0.0)
    assert _press("wwwsss") == STOP  # back to exactly zero, no float residue
    assert _press(["w", "a", "space"]) == STOP
    assert _press(["x", "unknown", "escape"], FORWARD) == FORWARD  # nothing to do with motion


def test_the_keyboard_adds_no_more_than_its_maximum() -> None:
    assert _press("w" * 50) == VelocityCommand(CFG.key_max_speed_m_s, 0.0, 0.0)
    assert _press("d" * 50) == VelocityCommand(0.0, 0.0, -CFG.key_max_yaw_rad_s)
    assert _press("w" * 50 + "s") == VelocityCommand(0.09, 0.0, 0.0)


@given(st.lists(st.sampled_from(["up", "down", "left", "right", "w", "a", "s", "d", "q", "e",
                                 "shift+left", "shift+right", "space", "x"]), max_size=60))
def test_any_keys_give_a_command_the_holder_takes(keys: list[str]) -> None:
    cmd = _press(keys)
    assert command_problem(cmd) is None
    assert abs(cmd.vx) <= CFG.key_max_speed_m_s and abs(cmd.vy) <= CFG.key_max_speed_m_s
    assert abs(cmd.yaw_rate) <= CFG.key_max_yaw_rad_s


# ---- the keyboard shell -----------------------------------------------------------------------------

def _wait_for(check: Callable[[], bool], timeout_s: float = 3.0) -> None:
    end = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < end, "timed out waiting"
        time.sleep(0.01)


@pytest.fixture
def pipe() -> Iterator[tuple[int, int]]:
    read_fd, write_fd = os.pipe()
    yield read_fd, write_fd
    for fd in (read_fd, write_fd):
        with contextlib.suppress(OSError):  # the test may have closed it (EOF)
            os.close(fd)


def _newest(teleop: TeleopInput) -> VelocityCommand | None:
    latest = teleop.latest()
    return None if latest is None else latest.command


def test_keys_on_a_pipe_drive_the_holder_and_a_held_speed_is_offered_again_and_again(
        pipe: tuple[int, int]) -> None:
    read_fd, write_fd = pipe
    teleop = TeleopInput()
    keyboard = KeyboardTeleop(teleop, CFG, read_fd, repeat_s=REPEAT_S)
    keyboard.start()
    try:
        os.write(write_fd, b"w\x1b[")  # an arrow split across two writes
        _wait_for(lambda: _newest(teleop) == VelocityCommand(0.01, 0.0, 0.0))
        os.write(write_fd, b"Aa")
        _wait_for(lambda: _newest(teleop) == VelocityCommand(0.02, 0.0, 0.05))
        held = teleop.latest()
        assert held is not None
        # re-offered every REPEAT_S without a key: past the timeout (8 offers, 0.8 s) it still holds
        _wait_for(lambda: (n := teleop.latest()) is not None and n.seq - held.seq >= 8)
        again = teleop.latest()
        assert again is not None and again.command == held.command and again.source == "keyboard"
        assert again.t_s - held.t_s > TIMEOUT_S  # held past the timeout by the re-offers alone
        assert time.monotonic() - again.t_s < TIMEOUT_S  # the newest is always well within the timeout
        os.write(write_fd, b" ")
        _wait_for(lambda: keyboard.command == STOP)
        _wait_for(lambda: _newest(teleop) == STOP)
        stopped_at, passes = teleop.counters().accepted, keyboard.passes
        _wait_for(lambda: keyboard.passes >= passes + 3)  # three repeats without a key
        assert teleop.counters().accepted == stopped_at  # quiet while stopped
        os.write(write_fd, b"w")
        _wait_for(lambda: keyboard.command == VelocityCommand(0.01, 0.0, 0.0))
        os.close(write_fd)  # EOF: the keyboard is gone, and says stop at once
        _wait_for(lambda: not keyboard.running)
        assert _newest(teleop) == STOP
    finally:
        keyboard.stop()
    assert keyboard.keys == 5  # w, up, a, space, w


def test_the_repeat_interval_is_passed_in_and_positive() -> None:
    with pytest.raises(ValueError, match="repeat_s"):
        KeyboardTeleop(TeleopInput(), CFG, 0, repeat_s=0.0)


def test_on_a_terminal_cbreak_mode_while_running_and_restored_after() -> None:
    controller, terminal = pty.openpty()
    try:
        before = termios.tcgetattr(terminal)
        assert before[3] & termios.ICANON and before[3] & termios.ECHO
        teleop = TeleopInput()
        keyboard = KeyboardTeleop(teleop, CFG, terminal, repeat_s=REPEAT_S)
        keyboard.start()
        os.write(controller, b"\x1b[A")  # typed at the terminal
        _wait_for(lambda: keyboard.command == VelocityCommand(0.01, 0.0, 0.0))
        during = termios.tcgetattr(terminal)
        assert not during[3] & termios.ICANON and not during[3] & termios.ECHO
        assert during[3] & termios.ISIG  # Ctrl-C still interrupts
        keyboard.stop()
        assert not keyboard.running
        assert termios.tcgetattr(terminal) == before
        assert _newest(teleop) == STOP  # a driving keyboard says stop as it goes
    finally:
        os.close(controller)
        os.close(terminal)
