"""Teleop's input cores (hlc/teleop/): the command holder and its timeout, what is refused, the
keyboard's keys and commands, the config table, the /hlc/cmd_vel record; and the keyboard
shell on a pipe and on a pseudo-terminal."""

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
from hlc.teleop import (
    STOP,
    KeyboardTeleop,
    TeleopInput,
    TwistCommand,
    cmd_vel_body,
    command_problem,
    key_to_command,
    parse_keys,
)
from mcaplog import topics as T

CFG = TeleopConfig()
FORWARD = TwistCommand(0.05, 0.0, 0.0)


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

def test_the_newest_command_holds_until_the_timeout_then_stop() -> None:
    teleop = TeleopInput(0.5)
    assert teleop.current(0.0) == STOP  # nothing yet
    assert teleop.reading(0.0).source == "none" and teleop.reading(0.0).timed_out
    assert teleop.offer(FORWARD, 10.0, "live")
    assert teleop.current(10.0) == FORWARD
    assert teleop.current(10.499) == FORWARD
    assert teleop.current(10.5) == STOP  # "not arrived for 0.5 s"
    reading = teleop.reading(10.6)
    assert (reading.command, reading.source, reading.timed_out) == (STOP, "live", True)
    assert reading.age_s == pytest.approx(0.6)
    turn = TwistCommand(0.0, 0.0, 0.2)
    teleop.offer(turn, 11.0, "keyboard")  # a new one revives it
    assert teleop.current(11.1) == turn and teleop.reading(11.1).source == "keyboard"
    assert teleop.reading(11.1).accepted == 2


def test_an_older_arrival_does_not_replace_a_newer_command() -> None:
    teleop = TeleopInput(0.5)
    teleop.offer(FORWARD, 5.0, "live")
    assert teleop.offer(TwistCommand(-0.05, 0.0, 0.0), 4.9, "keyboard")  # taken, but older
    assert teleop.current(5.1) == FORWARD
    assert teleop.reading(5.1).accepted == 2


@pytest.mark.parametrize("bad", [
    TwistCommand(math.nan, 0.0, 0.0), TwistCommand(0.0, math.inf, 0.0), TwistCommand(0.0, 0.0, -math.inf),
    TwistCommand(10.1, 0.0, 0.0), TwistCommand(8.0, 8.0, 0.0), TwistCommand(0.0, 0.0, 20.5),
])
def test_malformed_commands_are_refused_counted_and_never_stored(bad: TwistCommand) -> None:
    teleop = TeleopInput(0.5)
    teleop.offer(FORWARD, 1.0, "live")
    assert command_problem(bad) is not None
    assert teleop.offer(bad, 1.1, "live") is False
    reading = teleop.reading(1.2)
    assert reading.command == FORWARD  # the good one still holds, and still times out from 1.0
    assert (reading.accepted, reading.refused, reading.bad_messages) == (1, 1, 0)
    assert reading.last_problem.startswith("live: ")
    assert teleop.current(1.5) == STOP


def test_fast_is_not_malformed() -> None:
    # clamping is the velocity command's: the holder passes anything sane on as it is
    assert command_problem(TwistCommand(3.0, -2.0, 10.0)) is None
    teleop = TeleopInput(0.5)
    assert teleop.offer(TwistCommand(3.0, -2.0, 10.0), 0.0, "replay")
    assert teleop.current(0.1) == TwistCommand(3.0, -2.0, 10.0)


def test_bad_messages_are_counted_with_their_reason() -> None:
    teleop = TeleopInput(0.5)
    teleop.bad_message("live: not JSON")
    reading = teleop.reading(0.0)
    assert (reading.bad_messages, reading.last_problem, reading.command) == (1, "live: not JSON", STOP)


def test_a_timeout_must_be_positive() -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        TeleopInput(0.0)


@given(st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(0.0, 0.2)), min_size=1, max_size=30),
       st.floats(0.05, 2.0))
def test_current_is_the_newest_offer_or_stop_after_the_timeout(steps: list[tuple[float, float]],
                                                               timeout: float) -> None:
    teleop = TeleopInput(timeout)
    t = 0.0
    for vx, gap in steps:
        t += gap
        teleop.offer(TwistCommand(vx, 0.0, 0.0), t, "live")
        assert teleop.current(t).vx_m_s == vx
    newest = steps[-1][0]
    assert teleop.current(t + timeout * 0.99).vx_m_s == newest
    assert teleop.current(t + timeout * 1.001) == STOP


def test_offers_from_threads_are_all_counted() -> None:
    teleop = TeleopInput(0.5)

    def source(sign: float) -> None:
        for i in range(2000):
            teleop.offer(TwistCommand(sign * 0.01, 0.0, 0.0), float(i), "live")

    threads = [threading.Thread(target=source, args=(s,)) for s in (1.0, -1.0)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert teleop.reading(1999.0).accepted == 4000
    assert abs(teleop.current(1999.0).vx_m_s) == 0.01


# ---- the /hlc/cmd_vel record -------------------------------------------------------------------

def test_the_record_fits_its_schema() -> None:
    topic = T.BY_NAME["/hlc/cmd_vel"]
    assert (topic.process, topic.message_encoding) == ("hlc", "json")
    teleop = TeleopInput(0.5)
    before = cmd_vel_body(teleop.reading(0.0))
    assert before["source"] == "none" and before["age_s"] == -1.0 and before["timed_out"] is True
    teleop.offer(TwistCommand(0.04, -0.01, 0.2), 1.0, "keyboard")
    teleop.offer(TwistCommand(math.nan, 0.0, 0.0), 1.0, "live")
    teleop.bad_message("x")
    body = cmd_vel_body(teleop.reading(1.25))
    assert set(body) == set(topic.json_schema["properties"])  # type: ignore[index]
    assert T.decode(topic, T.encode_json(topic, body)) == body  # validates against the schema
    assert body == {"vx_m_s": 0.04, "vy_m_s": -0.01, "yaw_rate_rad_s": 0.2, "source": "keyboard",
                    "age_s": 0.25, "timed_out": False, "accepted": 1, "refused": 1, "bad_messages": 1,
                    "client_ignored": 0}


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


def _press(keys: str | list[str], start: TwistCommand = STOP) -> TwistCommand:
    cmd = start
    for key in keys:
        cmd = key_to_command(key, cmd, CFG)
    return cmd


def test_keys_step_the_command() -> None:
    assert _press("ww") == TwistCommand(0.02, 0.0, 0.0)
    assert _press(["up", "up", "up", "down"]) == TwistCommand(0.02, 0.0, 0.0)
    assert _press("a") == TwistCommand(0.0, 0.0, 0.05)  # yaw left is positive
    assert _press(["right", "d"]) == TwistCommand(0.0, 0.0, -0.1)
    assert _press(["q", "shift+left", "e"]) == TwistCommand(0.0, 0.01, 0.0)  # sideways left positive
    assert _press(["shift+right"]) == TwistCommand(0.0, -0.01, 0.0)
    assert _press("wwwsss") == STOP  # back to exactly zero, no float residue
    assert _press(["w", "a", "space"]) == STOP
    assert _press(["x", "unknown", "escape"], FORWARD) == FORWARD  # nothing to do with motion


def test_the_keyboard_adds_no_more_than_its_maximum() -> None:
    assert _press("w" * 50) == TwistCommand(CFG.key_max_speed_m_s, 0.0, 0.0)
    assert _press("d" * 50) == TwistCommand(0.0, 0.0, -CFG.key_max_yaw_rad_s)
    assert _press("w" * 50 + "s") == TwistCommand(0.09, 0.0, 0.0)


@given(st.lists(st.sampled_from(["up", "down", "left", "right", "w", "a", "s", "d", "q", "e",
                                 "shift+left", "shift+right", "space", "x"]), max_size=60))
def test_any_keys_give_a_command_the_holder_takes(keys: list[str]) -> None:
    cmd = _press(keys)
    assert command_problem(cmd) is None
    assert abs(cmd.vx_m_s) <= CFG.key_max_speed_m_s and abs(cmd.vy_m_s) <= CFG.key_max_speed_m_s
    assert abs(cmd.yaw_rate_rad_s) <= CFG.key_max_yaw_rad_s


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


def test_keys_on_a_pipe_drive_the_holder_and_a_held_speed_outlives_the_timeout(
        pipe: tuple[int, int]) -> None:
    read_fd, write_fd = pipe
    teleop = TeleopInput(0.5)
    keyboard = KeyboardTeleop(teleop, CFG, read_fd)
    keyboard.start()
    try:
        os.write(write_fd, b"w\x1b[")  # an arrow split across two writes
        _wait_for(lambda: teleop.current(time.monotonic()).vx_m_s == 0.01)
        os.write(write_fd, b"Aa")
        _wait_for(lambda: teleop.current(time.monotonic()) == TwistCommand(0.02, 0.0, 0.05))
        time.sleep(0.8)  # longer than the timeout: re-offered meanwhile, so it holds
        assert teleop.current(time.monotonic()) == TwistCommand(0.02, 0.0, 0.05)
        assert teleop.reading(time.monotonic()).source == "keyboard"
        os.write(write_fd, b" ")
        _wait_for(lambda: keyboard.command == STOP)
        stopped_at = teleop.reading(time.monotonic()).accepted
        time.sleep(0.35)
        assert teleop.reading(time.monotonic()).accepted == stopped_at  # quiet while stopped
        os.write(write_fd, b"w")
        _wait_for(lambda: keyboard.command == TwistCommand(0.01, 0.0, 0.0))
        os.close(write_fd)  # EOF: the keyboard is gone, and says stop at once
        _wait_for(lambda: not keyboard.running)
        assert teleop.current(time.monotonic()) == STOP and not teleop.reading(time.monotonic()).timed_out
    finally:
        keyboard.stop()
    assert keyboard.keys == 5  # w, up, a, space, w


def test_on_a_terminal_cbreak_mode_while_running_and_restored_after() -> None:
    controller, terminal = pty.openpty()
    try:
        before = termios.tcgetattr(terminal)
        assert before[3] & termios.ICANON and before[3] & termios.ECHO
        teleop = TeleopInput(0.5)
        keyboard = KeyboardTeleop(teleop, CFG, terminal)
        keyboard.start()
        os.write(controller, b"\x1b[A")  # typed at the terminal
        _wait_for(lambda: keyboard.command == TwistCommand(0.01, 0.0, 0.0))
        during = termios.tcgetattr(terminal)
        assert not during[3] & termios.ICANON and not during[3] & termios.ECHO
        assert during[3] & termios.ISIG  # Ctrl-C still interrupts
        keyboard.stop()
        assert not keyboard.running
        assert termios.tcgetattr(terminal) == before
        assert teleop.current(time.monotonic()) == STOP  # a driving keyboard says stop as it goes
    finally:
        os.close(controller)
        os.close(terminal)
