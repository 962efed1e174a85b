"""The keyboard as a teleop source: a thread reading a terminal (or any fd), offering the
command its keys build up (hlc/teleop/keys.py says which key does what).

A key press changes the command and offers it at once. A command other than stop is offered
again every `repeat_s` (the shell passes `hlc.command.timeout_s / REPEATS_PER_TIMEOUT`), so it holds while
the keyboard is there — a person sets a speed and lets go of the keys — and the velocity
command's timeout stops the robot once the keyboard thread is gone. A stop is offered once and
then the keyboard goes quiet, so an idle keyboard does not talk over the Foxglove panel (the
newest command wins, whichever source sent it) — but space offers stop every time, over
whatever the panel sent. At the end of input (EOF) or `stop()` a keyboard that was driving
offers stop.

On a terminal it is put in cbreak mode (keys arrive as pressed, unechoed; Ctrl-C still
interrupts) and restored however the thread ends; anything else (a pipe, a file) is read as it
is: `robot3 sim --teleop` forwards its terminal's keys to the HLC's stdin through a pipe.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import time
import tty
from collections.abc import Callable

from config.schema import TeleopConfig
from hlc.command import STOP, VelocityCommand
from hlc.teleop.holder import TeleopInput
from hlc.teleop.keys import STOP_KEYS, key_to_command, parse_keys

_READ_BYTES = 64
# a held command is offered this many times per hlc.command.timeout_s (the shell passes
# repeat_s = timeout_s / REPEATS_PER_TIMEOUT): four lost in a row and it still holds
REPEATS_PER_TIMEOUT = 5


class KeyboardTeleop:
    """Keys from `fd` to `teleop`, on a thread of its own (`start`, `stop`)."""

    def __init__(self, teleop: TeleopInput, cfg: TeleopConfig, fd: int, *, repeat_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not repeat_s > 0.0:
            raise ValueError(f"KeyboardTeleop: repeat_s must be positive, got {repeat_s!r}")
        self.teleop = teleop
        self.cfg = cfg
        self.fd = fd
        self.clock = clock
        self.repeat_s = repeat_s  # a held command re-offered well within the velocity command's timeout
        self.command: VelocityCommand = STOP
        self.keys = 0  # keys read
        self.passes = 0  # wake-ups of the loop: a key, or `repeat_s` without one
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("KeyboardTeleop: already started")
        self._thread = threading.Thread(target=self.run, name="teleop-keyboard", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 1.0) -> None:
        """End the thread (within `repeat_s`) and wait for it; the terminal is restored."""
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def run(self) -> None:
        """Read keys until EOF or `stop()`, the terminal in cbreak mode meanwhile."""
        saved = termios.tcgetattr(self.fd) if os.isatty(self.fd) else None
        try:
            if saved is not None:
                tty.setcbreak(self.fd, termios.TCSANOW)
            self._loop()
        finally:
            if saved is not None:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, saved)
            if self.command != STOP:  # stop now rather than at the timeout; an idle one says nothing
                self.command = STOP
                self.teleop.offer(STOP, self.clock(), "keyboard")

    def _loop(self) -> None:
        pending = b""  # an escape sequence split across reads
        while not self._stopping.is_set():
            readable, _, _ = select.select([self.fd], [], [], self.repeat_s)
            if readable:
                data = os.read(self.fd, _READ_BYTES)
                if not data:
                    return  # EOF: the terminal or pipe is gone
                keys, pending = parse_keys(pending + data)
            else:
                # nothing more came: an unfinished sequence was the escape key alone
                keys, pending = parse_keys(pending, final=True)
            self.passes += 1
            before = self.command
            for key in keys:
                self.command = key_to_command(key, self.command, self.cfg)
            self.keys += len(keys)
            # quiet while stopped, unless stop was just asked for (it overrides the panel too)
            stop_pressed = any(key in STOP_KEYS for key in keys)
            if self.command != STOP or self.command != before or stop_pressed:
                self.teleop.offer(self.command, self.clock(), "keyboard")
